"""Text that came from a file or a backend, made safe for a terminal or a markdown page.

`printable(s)`: every character that could move the cursor, recolour or retitle a terminal,
reorder the text around it or is not a character at all (C0/C1 controls such as ESC, CR, LF,
TAB, NUL and DEL; bidi overrides and isolates and other format characters; line and paragraph
separators; lone surrogates; unassigned code points) is shown as a visible repr-style escape
(`\\x1b`, `\\n`, `\\u202e`, `\\U000e0001`); everything else, backslashes included, is kept.
`md_escape(s)`: printable(s) with the markdown-active characters neutralised: backticks (code
spans and fences), `|` (table cells), `<`, `>` and `&` (raw HTML, entities) become HTML
entities or `\\|`, so the text renders literally in a table cell or a paragraph.
"""

from __future__ import annotations

__all__ = ["printable", "md_escape"]

_NAMED = {"\n": "\\n", "\r": "\\r", "\t": "\\t"}
_MD = {"&": "&amp;", "<": "&lt;", ">": "&gt;", "`": "&#96;", "|": "\\|"}


def _escape(ch: str) -> str:
    cp = ord(ch)
    if ch in _NAMED:
        return _NAMED[ch]
    if cp < 0x100:
        return f"\\x{cp:02x}"
    if cp < 0x10000:
        return f"\\u{cp:04x}"
    return f"\\U{cp:08x}"


def printable(s) -> str:
    """s (a str; anything else through str()) with every non-printable character escaped visibly."""
    s = s if isinstance(s, str) else str(s)
    if s.isprintable():
        return s
    return "".join(ch if ch.isprintable() else _escape(ch) for ch in s)


def md_escape(s) -> str:
    """printable(s) safe inside a markdown table cell or paragraph (no code span, fence, pipe or HTML)."""
    return "".join(_MD.get(ch, ch) for ch in printable(s))
