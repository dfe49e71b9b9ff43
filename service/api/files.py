"""Which files a request may make the service open: only its own run logs.

``POST /replays {"mcap_path": ...}`` accepts a run log under ``output.dir``:
the path (absolute, or relative to the service's working directory or to
``output.dir``) is resolved to its real path, symlinks and ``..`` included, and
must be a regular ``.mcap`` file inside the real ``output.dir``. Everything else
gets one and the same answer, :data:`NOT_A_RUN_LOG`, so the answer never says
whether some other file exists. Uploaded files are stored under a fixed name;
the client's file name is only checked (a plain name) and shown.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

NOT_A_RUN_LOG = (
    "not a run log of this service: give the mcap_path of one of its jobs (an .mcap file "
    "under output.dir) or upload the file"
)
MAX_NAME_CHARS = 255


class NotARunLogError(ValueError):
    """The path names no run log of this service (the message is :data:`NOT_A_RUN_LOG`)."""

    def __init__(self) -> None:
        super().__init__(NOT_A_RUN_LOG)


def _inside(real: Path, root: Path) -> bool:
    return real != root and real.is_relative_to(root)


def resolve_run_log(given: str, output_dir: str | Path) -> Path:
    """The real path of the run log ``given`` names under ``output_dir``.

    Raises
    ------
    NotARunLogError : outside ``output_dir`` (after resolving symlinks and ``..``),
        missing, not a regular file, not ``.mcap``, or not a usable path at all.
    """
    if not given or "\x00" in given or len(given) > 4096:
        raise NotARunLogError()
    root = Path(os.path.realpath(output_dir))
    path = Path(given)
    candidates = [path] if path.is_absolute() else [path, root / path]
    for candidate in candidates:
        try:
            real = Path(os.path.realpath(candidate))
            if not _inside(real, root) or real.suffix.lower() != ".mcap":
                continue
            if stat.S_ISREG(real.stat().st_mode):
                return real
        except (OSError, ValueError):
            continue
    raise NotARunLogError()


def check_upload_name(filename: str | None) -> str | None:
    """The client's name of an uploaded file if it is a plain file name (``None``: none given).

    Raises
    ------
    ValueError : a name with a directory part, ``.``/``..``, control characters or too long.
    """
    if filename is None or filename == "":
        return None
    if (
        "/" in filename or "\\" in filename or filename.strip() in (".", "..")
        or any(ord(c) < 32 or ord(c) == 127 for c in filename) or len(filename) > MAX_NAME_CHARS
    ):
        raise ValueError("the file name must be a plain name (no directory part, not . or ..)")
    return filename
