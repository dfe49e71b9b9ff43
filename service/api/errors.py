"""Short, always-encodable 422 bodies for invalid requests; the 503 of a store that is down.

FastAPI's own handler echoes each error's whole ``input``: 10 MB in, 10 MB
out; and a non-finite number (``1e400``, ``NaN``) or a deeply nested input
cannot be JSON-encoded at all (a 500). Here every error keeps its ``loc``
(which names the field), ``msg`` and ``type``; ``input`` only when it is a
scalar, strings cut to :data:`MAX_INPUT_CHARS`, non-finite numbers as text;
at most :data:`MAX_ERRORS` errors.
"""

from __future__ import annotations

import math
from typing import Any

from fastapi import Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

MAX_ERRORS = 10
MAX_INPUT_CHARS = 64
MAX_MSG_CHARS = 300


def _cut(text: str, n: int) -> str:
    return text if len(text) <= n else text[:n] + "..."


def safe_input(value: Any) -> tuple[bool, Any]:
    """``(shown, value)``: whether to show an error's input, and how (JSON-safe, short)."""
    if value is None or isinstance(value, bool | int) and abs(int(value)) < 2**63:
        return True, value
    if isinstance(value, float):
        return True, value if math.isfinite(value) else str(value)
    if isinstance(value, str):
        return True, _cut(value, MAX_INPUT_CHARS)
    return False, None


def short_errors(errors: list[dict]) -> list[dict]:
    """The first :data:`MAX_ERRORS` errors as ``{"type", "loc", "msg"[, "input"]}``."""
    out = []
    for err in errors[:MAX_ERRORS]:
        loc = [p if isinstance(p, int) else _cut(str(p), MAX_INPUT_CHARS)
               for p in err.get("loc", ())]
        item: dict[str, Any] = {"type": str(err.get("type", "value_error")), "loc": loc,
                                "msg": _cut(str(err.get("msg", "")).removeprefix("Value error, "),
                                            MAX_MSG_CHARS)}
        if "input" in err:
            shown, value = safe_input(err["input"])
            if shown:
                item["input"] = value
        out.append(item)
    if len(errors) > MAX_ERRORS:
        out.append({"type": "too_many_errors", "loc": [],
                    "msg": f"{len(errors) - MAX_ERRORS} more errors not shown"})
    return out


async def validation_error_handler(request: Request, exc: RequestValidationError) -> JSONResponse:
    """422 ``{"detail": [...]}`` in FastAPI's shape, but short and always encodable."""
    return JSONResponse({"detail": short_errors(list(exc.errors()))}, status_code=422)


async def store_error_handler(request: Request, exc: Exception) -> JSONResponse:
    """503 ``{"detail": ...}`` for a request the job store cannot answer now (it cannot be
    reached, or another service took this cell): one line, and how many of the running
    job's writes wait for it (they are made once it is back)."""
    kept = request.app.state.jobs.backlog.pending
    waiting = f"; {kept} write(s) of the running job are kept until it is back" if kept else ""
    return JSONResponse({"detail": f"the job store (api.store) cannot be used now: {exc}"
                                   f"{waiting}"},
                        status_code=503, headers={"Retry-After": "5"})
