#!/usr/bin/env python3
"""Set up the project's virtual environment and run its everyday tasks.

``python3 dev.py demo``  installs everything into ``.venv`` and calibrates the
built-in simulated cell; ``python3 dev.py test`` installs and runs the tests.
Only Python 3.11 and pip are needed: every dependency comes from PyPI.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = Path(os.environ.get("HANDEYE_VENV", ROOT / ".venv"))
BIN = VENV / ("Scripts" if os.name == "nt" else "bin")
PY = BIN / "python"


# Debian packages the tests drive for real, by the command each provides.
SYSTEM_COMMANDS = {
    "chromium": "chromium",  # the dashboard and the report in a real browser
    "chromedriver": "chromium-driver",
}


def ensure_system_packages() -> None:
    """apt-get install the Debian packages whose commands are missing (as root).

    Where that cannot be done (not root, no apt-get, no network) it says so; under
    CI (``CI=true``) that is an error, since the tests that need them then fail.
    """
    import shutil

    missing = sorted({pkg for cmd, pkg in SYSTEM_COMMANDS.items() if shutil.which(cmd) is None})
    if not missing:
        return
    ci = os.environ.get("CI", "").lower() in ("1", "true", "yes")
    can = shutil.which("apt-get") is not None and hasattr(os, "geteuid") and os.geteuid() == 0
    if not can:
        print(f"missing Debian packages {' '.join(missing)} (install them as root with "
              "apt-get); the tests that need them " + ("fail" if ci else "skip"), flush=True)
        if ci:
            raise SystemExit(2)
        return
    print(f"installing Debian packages: {' '.join(missing)}", flush=True)
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    subprocess.call(["apt-get", "update", "-qq"], env=env)
    rc = subprocess.call(["apt-get", "install", "-y", "-qq", "--no-install-recommends", *missing],
                         env=env)
    if rc != 0 and ci:
        raise SystemExit(f"apt-get install {' '.join(missing)} failed ({rc})")


def _stamp() -> str:
    return hashlib.sha256((ROOT / "pyproject.toml").read_bytes()).hexdigest()[:16]


def ensure_env() -> None:
    """Create ``.venv`` and install the project with its dev extras when needed."""
    stamp_file = VENV / ".handeye-installed"
    if stamp_file.exists() and stamp_file.read_text() == _stamp():
        return
    if not PY.exists():
        print(f"creating virtual environment in {VENV}", flush=True)
        venv.EnvBuilder(with_pip=True).create(VENV)
    print("installing handeye and its dependencies (first run only)", flush=True)
    subprocess.check_call([str(PY), "-m", "pip", "install", "-q", "--upgrade", "pip"])
    subprocess.check_call([str(PY), "-m", "pip", "install", "-q", "-e", f"{ROOT}[dev]"])
    stamp_file.write_text(_stamp())


def main(argv: list[str]) -> int:
    task = argv[0] if argv else "help"
    rest = argv[1:]
    if task == "demo":
        ensure_env()
        return subprocess.call(
            [str(BIN / "handeye"), "calibrate", "--config", str(ROOT / "configs/sim.yaml"), *rest]
        )
    if task == "test":
        ensure_env()
        ensure_system_packages()
        lint = subprocess.call([str(PY), "-m", "ruff", "check", str(ROOT)])
        tests = subprocess.call([str(PY), "-m", "pytest", "-q", *rest], cwd=ROOT)
        return tests or lint
    if task == "bench":
        ensure_env()
        names = rest or ["accuracy", "planning"]
        return max(
            subprocess.call([str(PY), str(ROOT / "benchmarks" / f"{n}.py")], cwd=ROOT)
            for n in names
        )
    print("usage: python3 dev.py demo|test|bench [args...]")
    return 0 if task == "help" else 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
