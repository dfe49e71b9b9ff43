"""Property: any mutation of a shipped config is either a good config or exit 2 with one line.

The mutations are what a new user does to a copy of ``configs/*.yaml``: a
value of the wrong type or out of range, NaN or infinity, a key deleted or
added, a list reversed, a line duplicated (a duplicate key), the file saved
in another encoding or cut short. Through ``handeye check-config`` (the
loader every command uses) the answer must be exit 0, or exit 2 with exactly
one line on stderr that names the file and then a key that exists (in the
file or in the schema) or the line of a file-level error, and no traceback.
A config that passes must also be usable: its guesses are rigid and the
planner's own request checks and home check accept it.
"""

from __future__ import annotations

import contextlib
import copy
import io
import math
import re
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import get_args

import numpy as np
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import BaseModel

from service.cli import main
from service.config import CellConfig, load_config

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
SHIPPED = sorted(CONFIGS.glob("*.yaml"))
TEXTS = {p.name: p.read_text() for p in SHIPPED}
DOCS = {name: yaml.safe_load(text) for name, text in TEXTS.items()}

ODD_VALUES = [None, True, False, "", "abc", "1.5", "ur5e", -1, 0, 1, 3, 10**9, -1e9, 1e300,
              math.nan, math.inf, -math.inf, [], [1, 2], [[1.0]], {}, {"a": 1}, 0.5, -0.5,
              3.2, 100.0, 2**63]
FACTORS = [-1.0, 0.0, 1e-3, 10.0, 1000.0]


def _paths(node, prefix=()):
    """Every path to a node (mapping keys and list indices)."""
    if prefix:
        yield prefix
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, prefix + (i,))


def _get(doc, path):
    for p in path:
        doc = doc[p]
    return doc


@st.composite
def mutated_config(draw) -> tuple[str, bytes]:
    """``(description, file bytes)`` of a mutated shipped config."""
    name = draw(st.sampled_from(sorted(DOCS)))
    doc = copy.deepcopy(DOCS[name])
    steps = [name]
    for _ in range(draw(st.integers(1, 3))):
        paths = list(_paths(doc))
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent, last = _get(doc, path[:-1]), path[-1]
        node = parent[last]
        kinds = ["replace", "replace", "delete"]
        if isinstance(node, dict):
            kinds.append("extra")
        if isinstance(node, int | float) and not isinstance(node, bool):
            kinds += ["scale", "scale"]
        if isinstance(node, list):
            kinds.append("reverse")
        kind = draw(st.sampled_from(kinds))
        if kind == "replace":
            parent[last] = draw(st.sampled_from(ODD_VALUES))
        elif kind == "delete":
            if isinstance(parent, dict):
                del parent[last]
            else:
                parent.pop(last)
        elif kind == "extra":
            node[draw(st.text("abcxyz_", min_size=1, max_size=6))] = draw(
                st.sampled_from(ODD_VALUES))
        elif kind == "scale":
            parent[last] = node * draw(st.sampled_from(FACTORS))
        else:
            parent[last] = node[::-1]
        steps.append(f"{kind} {'.'.join(map(str, path))}")
    text = yaml.safe_dump(doc, sort_keys=False) if len(steps) > 1 else TEXTS[name]
    how = draw(st.sampled_from(["utf8"] * 6 + ["dup-line", "dup-line", "latin1", "utf16",
                                              "truncate", "byte"]))
    steps.append(how)
    if how == "dup-line":
        source = draw(st.sampled_from([text, TEXTS[name]]))
        lines = source.splitlines(keepends=True)
        i = draw(st.integers(0, len(lines) - 1))
        return " / ".join(steps), "".join(lines[: i + 1] + lines[i:]).encode()
    if how == "latin1":
        return " / ".join(steps), ("# Zelle für die Kalibrierung\n" + text).encode("latin-1")
    if how == "utf16":
        return " / ".join(steps), text.encode("utf-16")
    raw = text.encode()
    if how == "truncate":
        return " / ".join(steps), raw[: draw(st.integers(0, len(raw)))]
    if how == "byte":
        i = draw(st.integers(0, len(raw)))
        return " / ".join(steps), raw[:i] + bytes([draw(st.integers(0, 255))]) + raw[i:]
    return " / ".join(steps), raw


def _models_in(annotation) -> list[type[BaseModel]]:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    return [m for a in get_args(annotation) for m in _models_in(a)]


def _in_schema(parts: list) -> bool:
    """Whether a dotted key is a field of :class:`CellConfig` (entries of mappings: any)."""
    models: list[type[BaseModel]] = [CellConfig]
    for part in parts:
        if isinstance(part, int):
            continue
        if not models:
            return True
        fields = [m.model_fields[part] for m in models if part in m.model_fields]
        if not fields:
            return False
        models = [m for f in fields for m in _models_in(f.annotation)]
    return True


def _in_doc(doc, parts: list) -> bool:
    for part in parts:
        if isinstance(doc, dict) and part in doc:
            doc = doc[part]
        elif isinstance(doc, dict) and str(part) in map(str, doc):
            doc = {str(k): v for k, v in doc.items()}[str(part)]
        elif isinstance(doc, list) and isinstance(part, int) and part < len(doc):
            doc = doc[part]
        else:
            return False
    return True


def _key_parts(key: str) -> list:
    parts: list = []
    for piece in key.split("."):
        m = re.fullmatch(r"([^\[\]]*)((?:\[\d+\])*)", piece)
        if m is None:
            return [piece]
        if m[1]:
            parts.append(m[1])
        parts.extend(int(i) for i in re.findall(r"\[(\d+)\]", m[2]))
    return parts


def _mutated_doc(raw: bytes):
    try:
        return yaml.safe_load(raw.decode("utf-8-sig"))
    except (UnicodeDecodeError, yaml.YAMLError):
        return None


FILE_LEVEL = re.compile(r"(not valid YAML( at line \d+, column \d+)?(: .+)?"
                        r"|not UTF-8 text \(byte 0x[0-9a-f]{2} at line \d+, column \d+\).*)")


def _assert_one_line_naming_file_and_key(stderr: str, path: Path, raw: bytes) -> None:
    assert "Traceback" not in stderr, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    prefix = f"handeye: error: {path}: "
    assert lines[0].startswith(prefix), lines[0]
    rest = lines[0][len(prefix):]
    if FILE_LEVEL.fullmatch(rest):
        return
    key, sep, message = rest.partition(": ")
    assert sep and message, rest
    if key == "(top level)":
        return
    parts = _key_parts(key)
    assert _in_schema(parts) or _in_doc(_mutated_doc(raw), parts), (key, rest)


def _assert_usable(path: Path) -> None:
    """A config that loads is one the planner accepts as a request, home included."""
    from planner.candidates import mount_points
    from planner.plan import _check_request
    from planner.safety import check_configuration
    from service.run.cell import plan_request
    from solver.transforms import is_rigid_transform

    cfg = load_config(path)
    X, Y = cfg.guesses()
    assert is_rigid_transform(X) and is_rigid_transform(Y)
    req = plan_request(cfg, X, Y)
    _check_request(req)
    assert np.all(np.isfinite(req.intrinsics.K)) and np.all(np.isfinite(req.intrinsics.dist))
    tool, T_base_camera = mount_points(cfg.setup, X, Y, req.target)
    assert check_configuration(req.model, req.q_home, req.q_home, req.envelope,
                               T_base_camera=T_base_camera, tool_points_flange=tool) is None
    for n, _, _ in req.envelope.keepout_planes:
        assert np.isclose(np.linalg.norm(n), 1.0)


def _run_in_process(path: Path) -> tuple[int, str]:
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        rc = main(["check-config", "--config", str(path)])
    return rc, err.getvalue()


@settings(max_examples=150, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(mutated_config())
def test_a_mutated_config_is_good_or_one_line_naming_file_and_key(case):
    how, raw = case
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "cell.yaml"
        path.write_bytes(raw)
        rc, stderr = _run_in_process(path)
        assert rc in (0, 2), (how, rc, stderr)
        if rc == 0:
            assert stderr == "", (how, stderr)
            _assert_usable(path)
        else:
            _assert_one_line_naming_file_and_key(stderr, path, raw)


@settings(max_examples=6, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(mutated_config())
def test_the_real_command_line_prints_no_traceback_for_a_mutated_config(case):
    how, raw = case
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "cell.yaml"
        path.write_bytes(raw)
        r = subprocess.run([sys.executable, "-m", "service.cli", "check-config", "--config",
                            str(path)], capture_output=True, text=True, timeout=120)
        assert r.returncode in (0, 2), (how, r.returncode, r.stderr)
        if r.returncode == 2:
            _assert_one_line_naming_file_and_key(r.stderr, path, raw)
        else:
            assert r.stdout.startswith(f"ok: {path}"), (how, r.stdout)
