"""What anonymous readers see: records without server paths.

When reads need no token (the loopback default), anyone on the machine may
read jobs, events and the transform, but not where the service keeps its
files: keys naming a path or folder are dropped and absolute paths inside
messages become ``<server path>``.
"""

from __future__ import annotations

import os
import re
from typing import Any

HIDDEN_PATH = "<server path>"
PATH_KEY = re.compile(r"(?:^|_)(?:path|paths|dir|folder|file)$", re.I)
_ABSOLUTE = re.compile(r"(?<![\w.:/])/(?:[^\s'\"`,;:()\[\]{}<>]+)")
_WINDOWS = re.compile(r"\b[A-Za-z]:\\[^\s'\"`,;()\[\]{}<>]*")


def is_path_key(key: object) -> bool:
    """``key`` names a server path (``mcap_path``, ``out_dir``, ``log_file``...)."""
    return isinstance(key, str) and PATH_KEY.search(key) is not None


def hide_paths(text: str, roots: list[str] | tuple[str, ...] = ()) -> str:
    """``text`` with every absolute path, and relative paths under ``roots``, hidden."""
    text = _WINDOWS.sub(HIDDEN_PATH, _ABSOLUTE.sub(HIDDEN_PATH, text))
    for root in sorted({r.rstrip("/") for r in roots if r and not os.path.isabs(r)}, key=len,
                       reverse=True):
        if root not in ("", "."):
            text = re.sub(rf"(?<![\w/.]){re.escape(root)}/[^\s'\"`,;()\[\]{{}}<>]*",
                          HIDDEN_PATH, text)
    return text


def anonymous_view(value: Any, roots: list[str] | tuple[str, ...] = ()) -> Any:
    """A copy of ``value`` without path-named keys (their value ``None`` at the top level
    of a record, so the record keeps its shape) and with paths in strings hidden."""
    if isinstance(value, dict):
        return {k: (None if is_path_key(k) else anonymous_view(v, roots))
                for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [anonymous_view(v, roots) for v in value]
    if isinstance(value, str):
        return hide_paths(value, roots)
    return value
