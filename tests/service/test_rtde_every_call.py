"""Every call the real ur_rtde 1.6.5 control client can make is answered; none hangs.

The method list comes from ``dir()`` of the real ``RTDEControlInterface`` in the
client subprocess; each method must be in ``tests/service/rtde_all_calls.py``
(called, with arguments) or in its ``SKIP`` (with a reason). Each call has its
own deadline: the client announces every call on stdout, and one that does not
return within ``CALL_TIMEOUT_S`` fails the test naming it.
"""

from __future__ import annotations

import json
import queue
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.service import rtde_all_calls, sim_fixtures
from tests.service.sim_fixtures import SimControllerProcess

pytestmark = [pytest.mark.timeout(300), pytest.mark.usefixtures("hard_timeout")]
hard_timeout = sim_fixtures.hard_timeout

ROOT = Path(__file__).resolve().parents[2]
CALL_TIMEOUT_S = 20.0

CLIENT = """
import json, socket, sys, tempfile, time
import rtde_control
from tests.service.rtde_all_calls import (
    CALLS, CUSTOM_SCRIPT, NOT_METHODS, POSE, Q, Q2, TCP, ZERO6,
)

HOST = {host!r}

def sim_request(cmd, **params):
    with socket.create_connection((HOST, {control_port}), timeout=5) as s:
        s.sendall((json.dumps(dict(cmd=cmd, **params)) + "\\n").encode())
        buf = b""
        while not buf.endswith(b"\\n"):
            buf += s.recv(65536)
    return json.loads(buf)

def say(kind, **data):
    print("@@" + json.dumps(dict(kind=kind, **data)), flush=True)

SCRIPT_FILE = tempfile.NamedTemporaryFile("w", suffix=".script", delete=False).name
with open(SCRIPT_FILE, "w") as f:
    f.write(CUSTOM_SCRIPT)
names = sorted(n for n in dir(rtde_control.RTDEControlInterface)
               if not n.startswith("_") and n not in NOT_METHODS and not n.isupper()
               and not n.startswith(("FEATURE_", "FLAG")))
say("methods", names=names)
c = rtde_control.RTDEControlInterface(HOST)
for i, (name, label, args) in enumerate(CALLS):
    if "after the stop is cleared" in label:
        time.sleep(0.3)
        sim_request("reset")
    say("start", i=i)
    try:
        result = getattr(c, name)(*eval(args))
        say("done", i=i, result=repr(result)[:120])
    except Exception as exc:
        say("raised", i=i, error=f"{{type(exc).__name__}}: {{exc}}"[:200])
say("end")
import os
os._exit(0)
"""


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory) -> Iterator[SimControllerProcess]:
    controller = sim_fixtures.start_sim_controller(tmp_path_factory.mktemp("every"),
                                                   time_scale=20.0)  # fmt: skip
    try:
        yield controller
    finally:
        controller.stop()


def _run_every_call(sim: SimControllerProcess) -> tuple[list[str], dict[int, dict], str | None]:
    """Method names, the result of each call, and why the run stopped early (None: it did not)."""
    code = textwrap.dedent(CLIENT.format(host=sim.host, control_port=sim.control_port))
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)  # fmt: skip
    lines: queue.Queue[str | None] = queue.Queue()

    def pump() -> None:
        for line in proc.stdout:
            lines.put(line)
        lines.put(None)

    threading.Thread(target=pump, daemon=True).start()
    names: list[str] = []
    results: dict[int, dict] = {}
    current: int | None = None
    other: list[str] = []
    deadline = time.monotonic() + 60.0  # the handshake
    try:
        while True:
            try:
                line = lines.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                what = "the handshake" if current is None else _label(current)
                return names, results, f"{what} did not return within its deadline"
            if line is None:
                return names, results, "the client ended early:\n" + "".join(other[-30:])
            if not line.startswith("@@"):
                other.append(line)
                continue
            msg = json.loads(line[2:])
            if msg["kind"] == "methods":
                names = msg["names"]
            elif msg["kind"] == "start":
                current = msg["i"]
                deadline = time.monotonic() + CALL_TIMEOUT_S
            elif msg["kind"] in ("done", "raised"):
                results[msg["i"]] = msg
            elif msg["kind"] == "end":
                return names, results, None
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(5.0)


def _label(i: int) -> str:
    name, label, _ = rtde_all_calls.CALLS[i]
    return f"{name}{label}"


def test_every_control_interface_method_is_called_or_skipped_with_a_reason(sim):
    sim.reset()
    names, _, failure = _run_every_call(sim)
    assert failure is None
    called = {name for name, _, _ in rtde_all_calls.CALLS}
    assert len(names) > 60
    assert sorted(set(names) - called - set(rtde_all_calls.SKIP)) == []
    assert all(reason.strip() for reason in rtde_all_calls.SKIP.values())


def test_every_call_returns_and_the_controller_answers_each_one(sim):
    sim.reset()
    _, results, failure = _run_every_call(sim)
    assert failure is None
    assert sorted(results) == list(range(len(rtde_all_calls.CALLS)))
    raised = {rtde_all_calls.CALLS[i][0]: r["error"] for i, r in results.items()
              if r["kind"] == "raised"}  # fmt: skip
    assert set(raised) == set(rtde_all_calls.CLIENT_REFUSES)
    assert all("output_double_register_6" in e for e in raised.values())
    fk = results[[k for k, c in enumerate(rtde_all_calls.CALLS)
                  if c[:2] == ("getForwardKinematics", "(q, tcp_offset)")][0]]  # fmt: skip
    assert fk["kind"] == "done"
