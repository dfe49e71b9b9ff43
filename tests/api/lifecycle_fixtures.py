"""Helpers for the service-lifecycle tests and benchmarks: a served simulated cell on its own
loopback address, its event stream, and what ``/proc`` says about the server process."""

from __future__ import annotations

import contextlib
import json
import os
import resource
import signal
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import httpx
import yaml

from tests.api.server_fixtures import LiveServer, sim_doc
from tests.service.sim_fixtures import free_loopback_host

RUN_TIMEOUT_S = 280.0
TOKEN = "lifecycle-test-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def write_cell_yaml(tmp_path: Path, *, time_scale: float = 20.0, name: str = "cell.yaml",
                    **sections: dict) -> Path:
    """configs/sim.yaml with its database and runs under ``tmp_path`` and the simulated
    controller on a free loopback address; ``sections`` update top-level sections."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    doc = sim_doc(tmp_path, token=TOKEN)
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
    r = httpx.post(f"{server.url}/calibrations", json=body, headers=AUTH, timeout=30)
    assert r.status_code == 202, r.text
    return r.json()["id"]


def iter_sse(url: str, timeout_s: float = RUN_TIMEOUT_S, headers: dict | None = None):
    """Yield ``(kind, data)`` of an event stream as they come, until it closes
    (``headers``: :data:`AUTH` unless given)."""
    kind = None
    headers = AUTH if headers is None else headers
    with httpx.stream("GET", url, headers=headers,
                      timeout=httpx.Timeout(10.0, read=timeout_s)) as r:
        assert r.status_code == 200, r.status_code
        for line in r.iter_lines():
            if line.startswith("event: "):
                kind = line.removeprefix("event: ")
            elif line.startswith("data: ") and kind:
                yield kind, json.loads(line.removeprefix("data: "))


def sse_until(url: str, until=None, timeout_s: float = RUN_TIMEOUT_S,
              headers: dict | None = None) -> list[tuple[str, dict]]:
    """The events of a stream up to its ``end`` (or the first for which ``until`` is true)."""
    events = []
    for kind, data in iter_sse(url, timeout_s, headers):
        events.append((kind, data))
        if kind == "end" or (until and until(kind, data)):
            break
    return events


def wait_state(server: LiveServer, job_id: str, states: tuple[str, ...],
               timeout_s: float = RUN_TIMEOUT_S) -> dict:
    """The job's record once it is in one of ``states`` (read with the server's token)."""
    deadline = time.monotonic() + timeout_s
    job: dict = {}
    auth = server.auth
    while time.monotonic() < deadline:
        job = httpx.get(f"{server.url}/calibrations/{job_id}", headers=auth, timeout=30).json()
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


def descendants_of(pid: int) -> dict[int, str]:
    """Living processes below ``pid`` (its children, theirs, ...): ``{pid: command line}``."""
    out: dict[int, str] = {}
    todo = [pid]
    while todo:
        found = children_of(todo.pop())
        out.update(found)
        todo.extend(found)
    return out


def wait_children(pid: int, match: str, timeout_s: float = 30.0,
                  deep: bool = False) -> dict[int, str]:
    """Children of ``pid`` (``deep``: any process below it) whose command line contains
    ``match``, once there is one."""
    below = descendants_of if deep else children_of
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        found = {p: c for p, c in below(pid).items() if match in c}
        if found:
            return found
        time.sleep(0.05)
    raise AssertionError(f"nothing below {pid} runs {match!r}: {below(pid)}")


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


@dataclass
class CpuSeconds:
    """CPU time [s] (user + system) of a process and of its children it has reaped."""

    own: float
    children: float


def cpu_seconds(pid: int) -> CpuSeconds:
    fields = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()
    utime, stime, cutime, cstime = (int(v) / os.sysconf("SC_CLK_TCK") for v in fields[11:15])
    return CpuSeconds(own=utime + stime, children=cutime + cstime)


def kill_only(server: LiveServer, sig: int = signal.SIGKILL) -> None:
    """Signal the server process alone (not its process group: its children must cope)."""
    assert server.proc is not None
    os.kill(server.proc.pid, sig)


# a size-limited output area -------------------------------------------------------


class SizeLimitedArea:
    """``path`` holding at most ``size_bytes``: a tmpfs mounted there when the system lets
    us (root), else a file size limit (``RLIMIT_FSIZE``) on processes started inside
    :meth:`limit_children` (CPython ignores SIGXFSZ, so a write past it fails with EFBIG).

    ``kind`` says which: ``"tmpfs"`` (writes fail with ENOSPC) or ``"rlimit"``.
    """

    def __init__(self, path: Path, size_bytes: int):
        self.path = Path(path)
        self.size_bytes = int(size_bytes)
        self.path.mkdir(parents=True, exist_ok=True)
        self.kind = "rlimit"
        if os.geteuid() == 0:
            done = subprocess.run(
                ["mount", "-t", "tmpfs", "-o", f"size={self.size_bytes}", "tmpfs", str(self.path)],
                capture_output=True, text=True,
            )
            if done.returncode == 0:
                self.kind = "tmpfs"

    @contextlib.contextmanager
    def limit_children(self):
        """Processes started in this block cannot write files past the limit (rlimit kind)."""
        if self.kind != "rlimit":
            yield
            return
        old = resource.getrlimit(resource.RLIMIT_FSIZE)
        resource.setrlimit(resource.RLIMIT_FSIZE, (self.size_bytes, old[1]))
        try:
            yield
        finally:
            resource.setrlimit(resource.RLIMIT_FSIZE, old)

    def close(self) -> None:
        if self.kind == "tmpfs":
            subprocess.run(["umount", "-l", str(self.path)], capture_output=True)
            self.kind = "closed"


# soak and load ------------------------------------------------------------------------


@dataclass
class SoakRow:
    """One run of a soak: how it ended, how long it took [s], the server's resources after."""

    run: int
    state: str
    run_s: float
    stats: ProcStats
    children: list[str]
    left: list[str]  # what the runs started and did not end (run_children)


def job_run_s(job: dict) -> float:
    """The run's duration [s] as the server recorded it (started to finished)."""
    from datetime import datetime

    start, end = (datetime.fromisoformat(job[k]) for k in ("started_at", "finished_at"))
    return (end - start).total_seconds()


RUN_CHILDREN = ("service.sim", "spawn_main")  # the simulated controller, the ur_rtde worker


def run_children(pid: int) -> list[str]:
    """What the runs of the service ``pid`` started and must have ended: the processes its
    run processes started (the simulated controller, ur_rtde's worker), and a run process
    beyond the one kept warm for the next run. Not multiprocessing's resource tracker,
    which lives as long as the server."""
    direct = children_of(pid)
    grandchildren = [c for p in direct for c in children_of(p).values()]
    run_processes = [c for c in direct.values() if "spawn_main" in c]
    direct_sims = [c for c in direct.values() if "service.sim" in c]
    return grandchildren + direct_sims + run_processes[1:]


def _warm_run_process(pid: int) -> bool:
    return any("spawn_main" in c for c in children_of(pid).values())


def soak(server: LiveServer, n_runs: int, on_row=None, **body) -> list[SoakRow]:
    """``n_runs`` consecutive runs, each followed to its end; the server's resources after
    each (the children it started are given a moment to be reaped)."""
    rows = []
    for k in range(1, n_runs + 1):
        job = run_to_end(server, **body)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and (
            run_children(server.proc.pid) or not _warm_run_process(server.proc.pid)
        ):
            time.sleep(0.05)
        row = SoakRow(k, job["state"], job_run_s(job), proc_stats(server.proc.pid),
                      sorted(children_of(server.proc.pid).values()),
                      run_children(server.proc.pid))
        rows.append(row)
        if on_row:
            on_row(row)
    return rows


@dataclass
class LoadResult:
    """A run watched by concurrent readers."""

    job: dict
    readers: int
    requests: int
    errors: list[str]
    ends: list[dict]


def watched_run(server: LiveServer, n_readers: int, poll_s: float = 0.2, reader_nice: int = 0,
                **body) -> LoadResult:
    """Start a run and let ``n_readers`` clients watch it at once: the even ones follow its
    event stream to ``end``, the odd ones poll its record, the job list and ``/transform``
    every ``poll_s`` seconds. ``reader_nice`` > 0 runs the clients that many nice steps
    lower (standing in for readers on other machines, whose CPU the cell PC does not
    share)."""
    import threading

    from service.api.priority import lower_this_thread

    job_id = start_run(server, **body)
    errors: list[str] = []
    ends: list[dict] = []
    counts = [0] * n_readers
    lock = threading.Lock()
    done = threading.Event()

    def stream(k: int) -> None:
        lower_this_thread(reader_nice)
        try:
            events = sse_until(f"{server.url}/calibrations/{job_id}/events")
            counts[k] += 1
            with lock:
                ends.append(events[-1][1] if events and events[-1][0] == "end" else {})
        except Exception as e:  # noqa: BLE001 - every failure is counted
            with lock:
                errors.append(f"stream {k}: {type(e).__name__}: {e}")

    def poll(k: int) -> None:
        lower_this_thread(reader_nice)
        with httpx.Client(base_url=server.url, headers=AUTH, timeout=30) as client:
            while not done.is_set():
                for path in (f"/calibrations/{job_id}", "/calibrations?limit=5", "/transform"):
                    try:
                        r = client.get(path)
                        counts[k] += 1
                        if r.status_code >= 400 and not (path == "/transform"
                                                         and r.status_code == 404):
                            with lock:
                                errors.append(f"poll {k}: {path} -> {r.status_code}")
                    except httpx.HTTPError as e:
                        with lock:
                            errors.append(f"poll {k}: {path}: {type(e).__name__}: {e}")
                done.wait(poll_s)

    threads = [threading.Thread(target=stream if k % 2 == 0 else poll, args=(k,), daemon=True)
               for k in range(n_readers)]
    for t in threads:
        t.start()
    job = wait_state(server, job_id, ("succeeded", "failed", "cancelled", "interrupted"))
    done.set()
    for t in threads:
        t.join(60)
    return LoadResult(job, n_readers, sum(counts), errors, ends)
