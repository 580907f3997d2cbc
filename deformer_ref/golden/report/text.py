"""Text that came from a file or a backend, made safe for a terminal or a markdown report
(spec/golden-format.md GOLD-19).

`printable(s)` is for terminals: every character that is not printable (C0 and C1 controls
such as ESC, CR, LF, TAB, DEL, the bidi overrides and isolates, zero-width and other format
characters, lone surrogates, unassigned code points) is written as its repr-style escape
(`\\x1b`, `\\r`, `\\n`, `\\u202e`), so an ESC/OSC sequence, a fake line or a reordered line is
shown, never executed. A backslash is doubled only where it would otherwise read as such an
escape, so ordinary text (and Windows paths) stays as it was. `md_escape(s)` is for one cell or
line of markdown: `printable` first, then backticks, pipes, `<`, `>` and `&` escaped, so
a code fence, a table cell break or raw HTML in a message cannot break out of the report.
"""

from __future__ import annotations

import re

from ..._guard import text_of  # noqa: F401 (report.text.text_of: the one unprintable wording)

__all__ = ["printable", "md_escape"]

# a backslash that would read as one of the escapes printable() writes
_ESCAPE_LIKE = re.compile(r"\\(?=[xuUnrtab0\\])")


def _escape(ch: str) -> str:
    o = ord(ch)
    if ch in "\n\r\t":
        return {"\n": "\\n", "\r": "\\r", "\t": "\\t"}[ch]
    if o <= 0xFF:
        return f"\\x{o:02x}"
    if o <= 0xFFFF:
        return f"\\u{o:04x}"
    return f"\\U{o:08x}"


def printable(s) -> str:
    """`str(s)` with every non-printable character as a visible repr-style escape.

    Non-printable means `str.isprintable()` is false (controls, format characters such as the
    bidi overrides U+202A..U+202E and isolates U+2066..U+2069, separators other than the
    space, surrogates, unassigned code points). An object whose `__str__` raises gives
    "(unprintable <type>)". The result holds no control character, so it is one terminal line.
    """
    if not isinstance(s, str):
        try:
            s = str(s)
        except BaseException:  # a hostile __str__
            return f"(unprintable {type(s).__name__})"
    if s.isprintable():
        return s
    s = _ESCAPE_LIKE.sub(r"\\\\", s)
    return "".join(ch if ch.isprintable() else _escape(ch) for ch in s)


_MD = {"\\": "\\\\", "`": "\\`", "|": "\\|", "<": "&lt;", ">": "&gt;", "&": "&amp;", "*": "\\*", "_": "\\_"}
_MD_RE = re.compile(r"[\\`|<>&*_]")


def md_escape(s) -> str:
    """`printable(s)` made inert inside a markdown line or table cell.

    Backticks (so no code span or ``` fence opens or closes), pipes (no table cell break),
    backslashes, `*` and `_` are backslash-escaped; `<`, `>` and `&` become the HTML entities
    `&lt;` `&gt;` `&amp;` (no raw HTML, no tag). Newlines never survive (printable escapes them),
    so a value cannot start a new markdown block.
    """
    return _MD_RE.sub(lambda m: _MD[m.group(0)], printable(s))


def one_line(text, limit=500) -> str:
    """A reason fit for one report line: every non-printable character (newlines, NUL, ESC, bidi
    controls, lone surrogates) shown as a visible escape (printable), at most `limit` characters."""
    text = printable(text)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def describe(exc, where="") -> str:
    """'Type: message' of an exception on one printable line; `where` ('file:line in fn') is
    appended as ' (at where)' and survives the truncation of a long message."""
    msg = text_of(exc)
    head = f"{type(exc).__name__}: {msg}" if msg else type(exc).__name__
    if not where:
        return one_line(head)
    tail = one_line(f" (at {where})", 200)
    return one_line(head, 500 - len(tail)) + tail
