"""Children die with the service; at start it ends its own stale children and nothing else.

Real processes throughout: a parent is SIGKILLed and its child must be gone;
the registry's records point at real living processes.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from dataclasses import asdict, replace
from pathlib import Path

import pytest

from service.procs import ChildRegistry, identity, is_alive, registry_path

from .sim_fixtures import ROOT, free_loopback_host

GONE_WITHIN_S = 10.0  # generous: the child is gone once the kernel delivered the signal


def wait_gone(pid: int, timeout_s: float = GONE_WITHIN_S) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if not is_alive(pid):
            return True
        time.sleep(0.05)
    return False


def sleeper() -> subprocess.Popen:
    """A process of the test's own that sleeps; nothing else may end it."""
    return subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])


def dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def record(child: subprocess.Popen, owner_pid: int, **changes) -> dict:
    ident = identity(child.pid)
    assert ident is not None
    owner = identity(owner_pid)
    owner_fields = asdict(owner) if owner else {
        "pid": owner_pid, "start_ticks": 1, "boot_id": ident.boot_id, "cmdline": "gone"
    }
    return {**asdict(replace(ident, **changes)), "role": "sim-controller", "owner": owner_fields,
            "recorded_at": time.time()}


def write_records(path: Path, records: list[dict]) -> None:
    path.write_text(json.dumps({"version": 1, "children": records}))


@pytest.fixture
def processes():
    started: list[subprocess.Popen] = []
    yield started
    for p in started:
        if p.poll() is None:
            p.kill()
        p.wait(timeout=10)


def spawn_parent(code: str) -> tuple[subprocess.Popen, int]:
    """A parent process running ``code`` that prints its child's pid; (parent, child pid)."""
    parent = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(code)], cwd=ROOT, stdout=subprocess.PIPE,
        text=True, env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    line = parent.stdout.readline()
    assert line.strip().isdigit(), f"parent printed {line!r}"
    return parent, int(line)


# dying with the parent ----------------------------------------------------------

CHILD_DIES_WITH_PARENT = """
    import os, subprocess, sys, time
    code = ("import os, sys, time; from service.procs import die_with_parent; "
            "die_with_parent(int(sys.argv[1]), use_prctl=sys.argv[2] == '1'); "
            "print('ready', flush=True); time.sleep(120)")
    child = subprocess.Popen([sys.executable, "-c", code, str(os.getpid()), "{prctl}"],
                             stdout=subprocess.PIPE, text=True)
    child.stdout.readline()
    print(child.pid, flush=True)
    time.sleep(120)
"""


@pytest.mark.parametrize("prctl", ["1", "0"], ids=["parent-death-signal", "getppid-poll"])
def test_a_child_ends_when_its_parent_is_killed(processes, prctl):
    parent, child_pid = spawn_parent(CHILD_DIES_WITH_PARENT.format(prctl=prctl))
    processes.append(parent)
    assert is_alive(child_pid)
    parent.send_signal(signal.SIGKILL)
    parent.wait(timeout=10)
    assert wait_gone(child_pid), f"child {child_pid} outlived its parent"


def test_the_ur_rtde_worker_ends_with_its_parent_even_while_ur_rtde_blocks(processes):
    # a "controller" that accepts connections and never answers: ur_rtde's handshake blocks
    # holding the GIL, so the worker neither reads its pipe nor runs Python code
    host = free_loopback_host()
    listeners = []
    for port in (30004, 29999, 30001, 30002, 30003):
        s = socket.socket()
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind((host, port))
        s.listen(8)
        listeners.append(s)
    try:
        parent, worker_pid = spawn_parent(f"""
            import time
            from service.robot.ur import _Worker
            w = _Worker({host!r})
            w.conn.send(("connect", ()))
            time.sleep(1.0)
            print(w.process.pid, flush=True)
            time.sleep(120)
        """)
        processes.append(parent)
        assert is_alive(worker_pid)
        parent.send_signal(signal.SIGKILL)
        parent.wait(timeout=10)
        assert wait_gone(worker_pid), f"ur_rtde worker {worker_pid} outlived its parent"
    finally:
        for s in listeners:
            s.close()


# the registry ---------------------------------------------------------------------


def test_registry_lives_next_to_the_job_database(tmp_path):
    assert registry_path(tmp_path / "db" / "h.sqlite") == tmp_path / "db" / "h.sqlite.children.json"
    assert registry_path(":memory:") is None


def test_registry_records_a_child_with_its_identity_and_forgets_it(tmp_path, processes):
    reg = ChildRegistry(tmp_path / "c.json")
    child = sleeper()
    processes.append(child)
    reg.add(child.pid, "sim-controller")
    (rec,) = reg.records()
    assert rec["pid"] == child.pid and rec["role"] == "sim-controller"
    assert rec["start_ticks"] == identity(child.pid).start_ticks
    assert "time.sleep(120)" in rec["cmdline"] and rec["owner"]["pid"] == os.getpid()
    reg.remove(child.pid)
    assert reg.records() == []


def test_a_stale_child_of_a_dead_service_is_ended(tmp_path, processes):
    child = sleeper()
    processes.append(child)
    path = tmp_path / "c.json"
    write_records(path, [record(child, dead_pid())])
    ended = ChildRegistry(path).end_stale(grace_s=2.0)
    assert [r["pid"] for r in ended] == [child.pid]
    assert child.wait(timeout=10) == -signal.SIGTERM
    assert ChildRegistry(path).records() == []


def test_a_recycled_pid_is_left_alone(tmp_path, processes):
    other = sleeper()  # has the recorded pid now, but started at another time
    processes.append(other)
    path = tmp_path / "c.json"
    rec = record(other, dead_pid(), start_ticks=identity(other.pid).start_ticks - 100)
    write_records(path, [rec])
    assert ChildRegistry(path).end_stale(grace_s=0.5) == []
    assert other.poll() is None and is_alive(other.pid)
    assert ChildRegistry(path).records() == []


def test_a_forged_record_with_another_command_line_is_left_alone(tmp_path, processes):
    other = sleeper()
    processes.append(other)
    path = tmp_path / "c.json"
    write_records(path, [record(other, dead_pid(), cmdline="python\0-m\0service.sim\0")])
    assert ChildRegistry(path).end_stale(grace_s=0.5) == []
    assert other.poll() is None and is_alive(other.pid)


def test_a_child_of_a_living_service_is_left_alone_and_kept(tmp_path, processes):
    owner, child = sleeper(), sleeper()
    processes.extend([owner, child])
    path = tmp_path / "c.json"
    write_records(path, [record(child, owner.pid)])
    assert ChildRegistry(path).end_stale(grace_s=0.5) == []
    assert child.poll() is None
    assert [r["pid"] for r in ChildRegistry(path).records()] == [child.pid]


def test_an_unreadable_registry_ends_nothing(tmp_path):
    path = tmp_path / "c.json"
    path.write_text("{not json")
    assert ChildRegistry(path).end_stale() == []
