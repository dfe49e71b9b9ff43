"""Secrets never leave the service: redaction of configs, records, messages and logs.

A *secret key* is any mapping key named like a credential (``token``,
``password``, ``secret``, ``api_key``, ``credential``, ``private_key``); its
string value is replaced by :data:`REDACTED` wherever the service writes or
returns it (run logs, exports, API responses, log records). Values that are
not strings (``read_requires_token: true``, ``token: null``) say nothing secret
and stay. Secret *values* the service knows of (the API token, from the config,
``HANDEYE_TOKEN`` or the generated token file) are registered with
:func:`register_secret` and replaced in free text as well.
"""

from __future__ import annotations

import functools
import logging
import re
import threading
from collections.abc import Iterable
from typing import Any

import yaml

REDACTED = "<redacted>"
SECRET_KEY = re.compile(
    r"token|passw(?:or)?d|passphrase|secret|api[_-]?key|credential|private[_-]?key", re.I
)
MIN_SECRET_LEN = 6
_YAML_NON_SECRET = re.compile(
    r"^(?:~|null|true|false|yes|no|on|off|[-+]?(?:\d[\d_]*)?\.?\d+(?:e[-+]?\d+)?|\[\]|\{\})$",
    re.I,
)
_YAML_LINE = re.compile(
    r"^(?P<lead>\s*(?:-\s+)?)(?P<key>\"[^\"]*\"|'[^']*'|[^\s:#'\"][^:#]*?)\s*:"
    r"(?P<gap>[ \t]+|$)(?P<rest>.*)$"
)
_QUOTED = re.compile(r"'(?:[^']|'')*'(?=\s|$)|\"(?:[^\"\\]|\\.)*\"(?=\s|$)")
_TEXT_PAIR = re.compile(
    r"(?P<key>[\"']?[\w.-]*(?:token|passw(?:or)?d|passphrase|secret|api[_-]?key|credential|"
    r"private[_-]?key)[\w.-]*[\"']?\s*[:=]\s*)(?P<q>[\"']?)(?P<val>[^\s\"',;}]+)",
    re.I,
)
_BEARER = re.compile(r"(?P<key>\bBearer\s+)(?P<q>)(?P<val>[A-Za-z0-9._~+/=-]+)")

_HINT = re.compile(
    r"token|passw(?:or)?d|passphrase|secret|api[_-]?key|credential|private[_-]?key|bearer", re.I
)
"""A text without any of these words has no ``key=value`` pair or credential to hide."""

_lock = threading.Lock()
_known: set[str] = set()
_known_longest_first: tuple[str, ...] = ()


def is_secret_key(key: object) -> bool:
    """``key`` names a credential (``api_token``, ``password``, ``client_secret``...)."""
    return isinstance(key, str) and _names_a_secret(key)


@functools.lru_cache(maxsize=4096)
def _names_a_secret(key: str) -> bool:
    # records are redacted on every read: their few hundred keys come from a small set
    return SECRET_KEY.search(key) is not None


def register_secret(value: str | None) -> None:
    """Remember a secret value so :func:`redact_text` hides it in free text.

    Values shorter than :data:`MIN_SECRET_LEN` characters are not registered
    (replacing them everywhere would garble text); keys still hide them.
    """
    global _known_longest_first
    if isinstance(value, str) and len(value) >= MIN_SECRET_LEN:
        with _lock:
            _known.add(value)
            _known_longest_first = tuple(sorted(_known, key=len, reverse=True))


def known_secrets() -> tuple[str, ...]:
    """The registered secret values, longest first (so a longer one is hidden whole)."""
    return _known_longest_first


def redact_text(text: str, extra: Iterable[str] = ()) -> str:
    """``text`` with registered (and ``extra``) secret values, ``key=value`` /
    ``"key": "value"`` pairs with a secret key and ``Bearer`` credentials hidden."""
    if not isinstance(text, str) or not text:
        return text
    for value in (*known_secrets(), *(e for e in extra if len(e) >= MIN_SECRET_LEN)):
        if value in text:
            text = text.replace(value, REDACTED)
    if _HINT.search(text) is None:
        return text
    for pattern in (_TEXT_PAIR, _BEARER):
        text = pattern.sub(_hide_match, text)
    return text


def _hide_match(m: re.Match) -> str:
    if m.group("val") == REDACTED or _YAML_NON_SECRET.match(m.group("val")):
        return m.group(0)
    return f"{m.group('key')}{m.group('q')}{REDACTED}"


def redact(value: Any) -> Any:
    """A copy of ``value`` (dicts, lists, tuples, strings) with secrets hidden.

    Under a secret key a string becomes :data:`REDACTED`; every other string
    goes through :func:`redact_text`.
    """
    if isinstance(value, dict):
        return {k: (REDACTED if is_secret_key(k) and isinstance(v, str) and v else redact(v))
                for k, v in value.items()}
    if isinstance(value, list):
        return [redact(v) for v in value]
    if isinstance(value, tuple):
        return tuple(redact(v) for v in value)
    if isinstance(value, str):
        return redact_text(value)
    return value


def _secret_values(doc: Any) -> list[str]:
    found: list[str] = []
    if isinstance(doc, dict):
        for k, v in doc.items():
            if is_secret_key(k) and isinstance(v, str) and v:
                found.append(v)
            else:
                found.extend(_secret_values(v))
    elif isinstance(doc, list):
        for v in doc:
            found.extend(_secret_values(v))
    return found


def _redact_yaml_lines(text: str) -> str:
    lines = text.splitlines(keepends=True)
    out: list[str] = []
    skip_deeper_than: int | None = None
    for line in lines:
        body = line.rstrip("\r\n")
        indent = len(body) - len(body.lstrip())
        if skip_deeper_than is not None:
            if body.strip() == "" or indent > skip_deeper_than:
                continue
            skip_deeper_than = None
        m = _YAML_LINE.match(body)
        if not m or not is_secret_key(m.group("key").strip("\"'")):
            out.append(line)
            continue
        rest = m.group("rest")
        value, comment = rest, ""
        quoted = _QUOTED.match(rest)
        if quoted:
            value, comment = rest[:quoted.end()], rest[quoted.end():]
        elif rest[:1] not in ("'", '"'):
            hash_at = re.search(r"\s+#", rest)
            if hash_at:
                value, comment = rest[:hash_at.start()], rest[hash_at.start():]
        value = value.strip()
        if value == "" or _YAML_NON_SECRET.match(value) or value in (f"'{REDACTED}'", REDACTED):
            out.append(line)
            continue
        if value[:1] in ("|", ">"):
            skip_deeper_than = indent
            comment = ""
        ending = line[len(body):]
        out.append(f"{m.group('lead')}{m.group('key')}: '{REDACTED}'{comment}{ending}")
    return "".join(out)


def redact_yaml_text(text: str, extra: Iterable[str] = ()) -> str:
    """A YAML document's text with secret values hidden, comments and layout kept.

    Block-style ``key: value`` lines with a secret key are rewritten in place;
    then every secret value found by parsing (and ``extra``) is replaced where it
    still appears (flow mappings, comments, anchors). If the result still parses
    to a document with a secret left, the redacted document is dumped afresh
    (layout and comments lost, secrets not).
    """
    if not isinstance(text, str) or not text:
        return text
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError:
        doc = None
        secrets_in_doc: list[str] = []
    else:
        secrets_in_doc = [v for v in _secret_values(doc) if v != REDACTED]
    out = _redact_yaml_lines(text)
    for value in sorted({*secrets_in_doc, *extra}, key=len, reverse=True):
        if len(value) >= MIN_SECRET_LEN and value in out:
            out = out.replace(value, REDACTED)
    out = redact_text(out)
    if doc is None:
        return out
    try:
        again = yaml.safe_load(out)
    except yaml.YAMLError:
        again = None
    left = again is None or any(v != REDACTED for v in _secret_values(again)) or any(
        _occurs_as_value(v, out) for v in secrets_in_doc
    )
    return yaml.safe_dump(redact(doc), sort_keys=False) if left else out


def _occurs_as_value(value: str, text: str) -> bool:
    """``value`` appears in ``text`` as a whole word (short secrets the text pass missed)."""
    return re.search(rf"(?<![\w]){re.escape(value)}(?![\w])", text) is not None


class _Redactor:
    """A log record factory that hides secrets in each record's message.

    A record whose formatted message holds no secret keeps its ``msg`` and ``args``
    untouched: formatters that read the arguments (uvicorn's access log unpacks
    them) keep working. One that holds a secret gets its string arguments redacted
    one by one where that suffices, and otherwise the formatted, redacted message
    with no arguments.
    """

    def __init__(self, inner):
        self.inner = inner

    def __call__(self, *args, **kwargs) -> logging.LogRecord:
        record = self.inner(*args, **kwargs)
        try:
            message = record.getMessage()
        except Exception:  # a broken format string: leave it to the handler to report
            return record
        hidden = redact_text(message)
        if hidden != message:
            _hide_in_record(record, hidden)
        if record.exc_info and not record.exc_text:
            record.exc_text = redact_text(logging.Formatter().formatException(record.exc_info))
        return record


def _hide_in_record(record: logging.LogRecord, hidden_message: str) -> None:
    if isinstance(record.args, tuple) and record.args:
        msg = redact_text(str(record.msg))
        args = tuple(redact_text(a) if isinstance(a, str) else a for a in record.args)
        try:
            if msg % args == hidden_message:
                record.msg, record.args = msg, args
                return
        except (TypeError, ValueError):
            pass
    record.msg, record.args = hidden_message, None


def install_log_redaction() -> None:
    """Hide secrets in every log record of this process (idempotent)."""
    factory = logging.getLogRecordFactory()
    if not isinstance(factory, _Redactor):
        logging.setLogRecordFactory(_Redactor(factory))
