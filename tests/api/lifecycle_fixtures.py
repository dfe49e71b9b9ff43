"""Helpers for the service-lifecycle tests and benchmarks: a served simulated cell on its own
loopback address, its event stream, and what ``/proc`` says about the server process."""

from __future__ import annotations

import json
import os
import signal
import time
from dataclasses import dataclass
from pathlib import Path

import httpx
import yaml

from tests.api.server_fixtures import LiveServer, sim_doc
from tests.service.sim_fixtures import free_loopback_host

RUN_TIMEOUT_S = 280.0


def write_cell_yaml(tmp_path: Path, *, time_scale: float = 20.0, name: str = "cell.yaml",
                    **sections: dict) -> Path:
    """configs/sim.yaml with its database and runs under ``tmp_path`` and the simulated
    controller on a free loopback address; ``sections`` update top-level sections."""
    doc = sim_doc(tmp_path)
    doc["robot"]["host"] = free_loopback_host()
    doc["sim"]["time_scale"] = time_scale
    for key, value in sections.items():
        doc[key] = {**doc.get(key, {}), **value}
    path = tmp_path / name
    path.write_text(yaml.safe_dump(doc))
    return path


def cell_doc(path: Path) -> dict:
    return yaml.safe_load(path.read_text())


def start_run(server: LiveServer, **body) -> str:
    r = httpx.post(f"{server.url}/calibrations", json=body, timeout=30)
    assert r.status_code == 202, r.text
    return r.json()["id"]


def iter_sse(url: str, timeout_s: float = RUN_TIMEOUT_S):
    """Yield ``(kind, data)`` of an event stream as they come, until it closes."""
    kind = None
    with httpx.stream("GET", url, timeout=httpx.Timeout(10.0, read=timeout_s)) as r:
        assert r.status_code == 200, r.status_code
        for line in r.iter_lines():
            if line.startswith("event: "):
                kind = line.removeprefix("event: ")
            elif line.startswith("data: ") and kind:
                yield kind, json.loads(line.removeprefix("data: "))


def sse_until(url: str, until=None, timeout_s: float = RUN_TIMEOUT_S) -> list[tuple[str, dict]]:
    """The events of a stream up to its ``end`` (or the first for which ``until`` is true)."""
    events = []
    for kind, data in iter_sse(url, timeout_s):
        events.append((kind, data))
        if kind == "end" or (until and until(kind, data)):
            break
    return events


def wait_state(server: LiveServer, job_id: str, states: tuple[str, ...],
               timeout_s: float = RUN_TIMEOUT_S) -> dict:
    deadline = time.monotonic() + timeout_s
    job: dict = {}
    while time.monotonic() < deadline:
        job = httpx.get(f"{server.url}/calibrations/{job_id}", timeout=30).json()
        if job["state"] in states:
            return job
        time.sleep(0.2)
    raise AssertionError(f"job {job_id} not in {states} after {timeout_s} s: {job}")


def run_to_end(server: LiveServer, **body) -> dict:
    """Start a run, follow its events to ``end``; the job record."""
    job_id = start_run(server, **body)
    events = sse_until(f"{server.url}/calibrations/{job_id}/events")
    assert events and events[-1][0] == "end", events[-3:]
    return wait_state(server, job_id, ("succeeded", "failed", "cancelled", "interrupted"))


# /proc ------------------------------------------------------------------------------


def _ppid(pid: int) -> int | None:
    try:
        raw = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = raw[raw.rfind(")") + 2:].split()
    return None if fields[0] == "Z" else int(fields[1])


def children_of(pid: int) -> dict[int, str]:
    """Living child processes of ``pid``: ``{pid: command line}``."""
    out = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit() and _ppid(int(d.name)) == pid:
            try:
                out[int(d.name)] = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            except OSError:
                continue
    return out


def wait_children(pid: int, match: str, timeout_s: float = 30.0) -> dict[int, str]:
    """Children of ``pid`` whose command line contains ``match``, once there is one."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        found = {p: c for p, c in children_of(pid).items() if match in c}
        if found:
            return found
        time.sleep(0.05)
    raise AssertionError(f"no child of {pid} running {match!r}: {children_of(pid)}")


@dataclass
class ProcStats:
    """Resources of one process: open file descriptors, threads, resident memory [MiB]."""

    fds: int
    threads: int
    rss_mib: float
    children: int


def proc_stats(pid: int) -> ProcStats:
    status = Path(f"/proc/{pid}/status").read_text().splitlines()
    values = {line.split(":")[0]: line.split(":", 1)[1].strip() for line in status}
    return ProcStats(
        fds=len(os.listdir(f"/proc/{pid}/fd")),
        threads=int(values["Threads"]),
        rss_mib=int(values["VmRSS"].split()[0]) / 1024.0,
        children=len(children_of(pid)),
    )


def kill_only(server: LiveServer, sig: int = signal.SIGKILL) -> None:
    """Signal the server process alone (not its process group: its children must cope)."""
    assert server.proc is not None
    os.kill(server.proc.pid, sig)
