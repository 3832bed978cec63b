"""Input files checked before they are opened: one sentence instead of a traceback or a hang.

:func:`check_input_file` is called for every path a command opens for reading (``--config``,
``--scenario``, ``--dbc``, the files of ``calibrate`` and ``replay``): the path must exist,
be a regular file (a directory, a FIFO, a socket or a device is refused — opening a FIFO
would block until a writer comes, maybe forever) and be readable. Ports (``--serial``) are
devices legitimately and are not checked here.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

__all__ = ["InputFileError", "check_input_file", "file_kind"]


class InputFileError(ValueError):
    """An input path that cannot be read as a file; the message is one sentence,
    ``reason`` the part after the path (e.g. "is a directory: give a file")."""

    def __init__(self, message: str, reason: str = "") -> None:
        super().__init__(message)
        self.reason = reason or message


def _fail(name: str, sep: str, reason: str) -> InputFileError:
    return InputFileError(f"{name}{sep}{reason}", reason)


_KINDS = (
    (stat.S_ISFIFO, "a FIFO"),
    (stat.S_ISSOCK, "a socket"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
)


def file_kind(mode: int) -> str:
    """'a FIFO', 'a socket', … for a non-regular ``st_mode``."""
    for test, name in _KINDS:
        if test(mode):
            return name
    return "not a regular file"


def check_input_file(path, what: str = "file", option: str | None = None) -> Path:
    """``path`` as a Path once it is known to be a readable regular file; otherwise
    :class:`InputFileError` naming the option (when given), the path and the reason.
    Never opens the file (a FIFO would block)."""
    p = Path(path)
    name = f"{option} {path}" if option else f"{path}"
    try:
        st = os.stat(p)
    except FileNotFoundError:
        raise _fail(name, ": ", f"no such {what}") from None
    except NotADirectoryError:
        raise _fail(name, ": ", f"no such {what} (a parent is not a directory)") from None
    except PermissionError:
        raise _fail(name, ": ", "permission denied (cannot look into its directory)") from None
    except OSError as exc:
        raise _fail(name, ": ", f"cannot read it ({exc.strerror or exc})") from None
    if stat.S_ISDIR(st.st_mode):
        raise _fail(name, " ", f"is a directory: give a {what}")
    if not stat.S_ISREG(st.st_mode):
        raise _fail(name, " ", f"is not a regular file ({file_kind(st.st_mode)}): give a {what}")
    if not os.access(p, os.R_OK):
        raise _fail(name, ": ", "permission denied (the file is not readable)")
    return p
