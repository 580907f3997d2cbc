"""Report files (`check --report`, `invariants --report`) are written as the store's files are
(spec/golden-format.md GOLD-32): the path is checked before the run, the text goes to a temporary
file in the same directory and `os.replace`s the old report, so a failed or interrupted run
leaves the earlier report whole, and a symbolic link is refused, never followed.
"""

from __future__ import annotations

import os
import stat

from ..._io import _kind, write_atomic
from .text import printable


class ReportPathError(ValueError):
    """The --report path cannot take a report (the message names the path)."""


def check_target(path, extensions) -> str:
    """The report's path, checked before anything runs; ReportPathError if it is refused.

    Refused: another extension than `extensions`; a symbolic link (even a dangling one: os.replace
    would replace the link, a plain open would follow it); an existing directory, FIFO, socket or
    device; a missing parent directory or one that is not a writable directory."""
    shown = printable(path)
    if not isinstance(path, str) or not path.endswith(tuple(extensions)):
        raise ReportPathError(f"--report: expected {' or '.join('FILE' + e for e in extensions)}, got {shown!r}")
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        st = None
    except OSError as exc:
        raise ReportPathError(f"--report {shown}: cannot be examined ({exc.strerror or exc})") from None
    if st is not None and stat.S_ISLNK(st.st_mode):
        raise ReportPathError(f"--report {shown}: is a symbolic link; refused (a report never writes through a link)")
    if st is not None and not stat.S_ISREG(st.st_mode):
        raise ReportPathError(f"--report {shown}: is {_kind(st.st_mode)}, not a regular file; refused")
    parent = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(parent):
        raise ReportPathError(f"--report {shown}: the directory {printable(parent)} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ReportPathError(f"--report {shown}: the directory {printable(parent)} is not writable")
    return path


def refused(path, extensions) -> str:
    """'' when `path` is None or may take a report, else the one-line refusal (for stderr)."""
    try:
        path is None or check_target(path, extensions)
    except ReportPathError as exc:
        return f"deformer-ref: {exc}"
    return ""


def write(path, text: str) -> None:
    """Write `text` (UTF-8) at `path` atomically; a symbolic link that appeared since the check is
    replaced by the report, its target untouched."""
    data = text.encode("utf-8", "backslashreplace")
    write_atomic(path, lambda fh: fh.write(data))
