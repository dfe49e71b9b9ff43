"""A real HTTP server (uvicorn) for an app, in a thread, on a random loopback address."""

from __future__ import annotations

import random
import socket
import threading
import time

import uvicorn


def free_loopback_address() -> tuple[str, int]:
    """A random 127.x.y.z address and a free port on it (parallel runs never collide)."""
    rng = random.Random()
    for _ in range(50):
        host = f"127.{rng.randint(1, 254)}.{rng.randint(1, 254)}.{rng.randint(2, 254)}"
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            try:
                s.bind((host, 0))
            except OSError:
                continue
            return host, s.getsockname()[1]
    raise RuntimeError("no free loopback address")


class ThreadServer:
    """``uvicorn`` serving ``app`` on ``host:port`` until :meth:`stop`."""

    def __init__(self, app, host: str, port: int):
        self.host, self.port = host, port
        self.url = f"http://{host}:{port}"
        config = uvicorn.Config(app, host=host, port=port, log_level="warning",
                                lifespan="on", timeout_graceful_shutdown=2)
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, name="api-test-server",
                                       daemon=True)

    def start(self, timeout_s: float = 20.0) -> ThreadServer:
        self.thread.start()
        deadline = time.monotonic() + timeout_s
        while not self.server.started:
            if not self.thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError(f"the test server on {self.url} did not start")
            time.sleep(0.02)
        return self

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=10)

    def raw(self, request: bytes, timeout_s: float = 10.0) -> bytes:
        """Send raw bytes (head and any body), then read the answer until the server closes
        or a whole response has arrived."""
        with socket.create_connection((self.host, self.port), timeout=timeout_s) as s:
            s.sendall(request)
            data = b""
            while True:
                try:
                    chunk = s.recv(65536)
                except (ConnectionResetError, TimeoutError):
                    break
                if not chunk:
                    break
                data += chunk
                head, sep, body = data.partition(b"\r\n\r\n")
                if sep and b"content-length:" in head.lower():
                    n = int(head.lower().split(b"content-length:")[1].split(b"\r\n")[0])
                    if len(body) >= n:
                        break
            return data
