"""The API token: every request that moves the robot or changes state needs it.

Where it comes from, first found wins: ``HANDEYE_TOKEN``, ``api.token`` in the
config, else the token file next to the database (``api-token`` in the folder
of ``api.db_path``), which the service creates at its first start: 32 random
bytes, URL-safe, owner-only (0600). ``handeye token --config X`` prints it.
"""

from __future__ import annotations

import logging
import os
import secrets
import stat
from dataclasses import dataclass
from pathlib import Path

from service.config import CellConfig, ConfigError
from service.redaction import register_secret

log = logging.getLogger("handeye.api")

TOKEN_FILE = "api-token"
TOKEN_BYTES = 32


@dataclass(frozen=True)
class ApiToken:
    """The service's token and where it came from.

    Attributes
    ----------
    value : the token.
    source : ``"HANDEYE_TOKEN"``, ``"api.token"`` or the token file's path.
    created : this call generated it (the first start).
    """

    value: str
    source: str
    created: bool = False


def token_file(config: CellConfig) -> Path:
    """Where the generated token lives: next to the database (or in ``output.dir``)."""
    db = config.api.db_path
    folder = Path(config.output.dir) if db == ":memory:" else Path(db).parent
    return folder / TOKEN_FILE


def _read_token_file(path: Path) -> str:
    mode = path.stat().st_mode
    if not stat.S_ISREG(mode):
        raise ConfigError(f"{path}: the API token file is not a regular file")
    if mode & 0o077:
        os.chmod(path, 0o600)
        log.warning("%s was readable by others; made it owner-only (0600). Consider "
                    "deleting it so a new token is generated.", path)
    value = path.read_text(encoding="utf-8").strip()
    if not value:
        raise ConfigError(f"{path}: the API token file is empty; delete it and a new token is "
                          "generated at the next start")
    return value


def _create_token_file(path: Path) -> str | None:
    """Write a new random token owner-only; ``None`` if someone else created the file first."""
    path.parent.mkdir(parents=True, exist_ok=True)
    value = secrets.token_urlsafe(TOKEN_BYTES)
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        return None
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(value + "\n")
    return value


def resolve_token(config: CellConfig) -> ApiToken:
    """The service's token; generated and stored owner-only when none is configured.

    Raises
    ------
    ConfigError : the token file cannot be read or written.
    """
    env = os.environ.get("HANDEYE_TOKEN")
    if env:
        token = ApiToken(env, "HANDEYE_TOKEN")
    elif config.api.token:
        token = ApiToken(config.api.token, "api.token")
    else:
        path = token_file(config)
        try:
            value = None if path.exists() else _create_token_file(path)
            token = ApiToken(value, str(path), created=True) if value else ApiToken(
                _read_token_file(path), str(path))
        except OSError as e:
            raise ConfigError(f"{path}: cannot keep the API token there: "
                              f"{e.strerror or e}") from None
    register_secret(token.value)
    return token


def first_start_notice(token: ApiToken) -> str:
    """What ``serve`` prints once, when it generated the token."""
    return (
        f"handeye serve: generated the API token (stored owner-only in {token.source}):\n"
        f"  {token.value}\n"
        "Send it as `Authorization: Bearer <token>`; `handeye token --config <config>` "
        "prints it again."
    )
