"""Reading a file the user names (a map, a settings file): only a regular file, and only so much of it.

A device (``/dev/zero``) reads forever and a FIFO blocks the open until somebody writes: neither is
opened. A file larger than the caller's limit is refused before it is read.
"""

from __future__ import annotations

import stat
from pathlib import Path


class InputFileError(ValueError):
    """The file cannot be used as input; one line naming the problem and what to give instead."""


def read_text_file(path: str | Path, limit: int, what: str, kind: str) -> str:
    """The UTF-8 text of ``path`` (a leading BOM dropped); ``what`` names it ("map file"), ``kind`` the
    kind of file expected ("a GeoJSON file"), both for the messages."""
    shown = repr(str(path))
    path = Path(path)
    try:
        info = path.stat()
    except FileNotFoundError:
        raise InputFileError(f"{what} {shown} not found; give the path of {kind}") from None
    except OSError as exc:
        raise InputFileError(f"cannot read {what} {shown}: {exc.strerror or exc}") from None
    if stat.S_ISDIR(info.st_mode):
        raise InputFileError(f"{what} {shown} is a directory; give the path of {kind}")
    if not stat.S_ISREG(info.st_mode):
        raise InputFileError(f"{what} {shown} is not a regular file (a device, pipe or socket); give {kind}")
    too_big = InputFileError(f"{what} {shown} is larger than {limit:,} bytes; is it really {kind}?")
    if info.st_size > limit:
        raise too_big
    try:
        with open(path, "rb") as f:
            data = f.read(limit + 1)
    except OSError as exc:
        raise InputFileError(f"cannot read {what} {shown}: {exc.strerror or exc}") from None
    if len(data) > limit:
        raise too_big
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputFileError(f"{what} {shown} is not UTF-8 text (byte {exc.start}); save it as UTF-8") from None
