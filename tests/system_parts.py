"""Skip, or fail under CI, when a real part a test needs is missing.

``python3 dev.py`` installs these parts (Debian packages such as
``poppler-utils`` and ``aravis-tools``); a developer machine without them
skips the tests, CI (env ``CI=true``) fails them, as the project requires.
"""

from __future__ import annotations

import os
import shutil

import pytest


def under_ci() -> bool:
    """Whether the tests run under CI (env ``CI`` set to true/1/yes)."""
    return os.environ.get("CI", "").strip().lower() in ("1", "true", "yes")


def missing(reason: str) -> None:
    """Fail under CI, skip elsewhere, saying what is missing and how to get it."""
    if under_ci():
        pytest.fail(f"{reason} (CI=true: required; python3 dev.py installs it)")
    pytest.skip(f"{reason}; python3 dev.py installs it")


def require_program(name: str, package: str) -> str:
    """The path of program ``name``; skip/fail when it is not installed."""
    path = shutil.which(name)
    if path is None:
        missing(f"{name} not found (Debian package {package})")
    return path
