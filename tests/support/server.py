"""The real server in a subprocess (``python -m app serve``), for browser and HTTP tests."""

from __future__ import annotations

import html
import http.client
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field, replace
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

import httpx

from tests.support.postgres import free_port

PROJECT_ROOT = Path(__file__).resolve().parents[2]


@dataclass
class LiveServer:
    var_dir: Path
    env: dict[str, str] = field(default_factory=dict)
    workers: int = 1
    port: int = field(default_factory=free_port)
    process: subprocess.Popen[bytes] | None = None

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def log_path(self) -> Path:
        return self.var_dir / "server.log"

    def start(self, timeout: float = 120.0, wait: bool = True) -> None:
        """Start the server and (``wait``) wait until it answers ``/healthz``."""
        env = {
            **os.environ,
            "CALIB_VAR_DIR": str(self.var_dir),
            "CALIB_LOG_LEVEL": "warning",
            **self.env,
        }
        self.var_dir.mkdir(parents=True, exist_ok=True)
        log = self.log_path.open("ab")
        self.process = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "app",
                "serve",
                "--host",
                "127.0.0.1",
                "--port",
                str(self.port),
                "--workers",
                str(self.workers),
            ],
            cwd=PROJECT_ROOT,
            env=env,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        if not wait:
            return
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"server exited early:\n{self.log()}")
            try:
                if httpx.get(f"{self.base_url}/healthz", timeout=2).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        self.stop()
        raise RuntimeError(f"server did not answer /healthz within {timeout} s:\n{self.log()}")

    def successor(self) -> LiveServer:
        """A server for after this one has stopped: the same port, var dir, database and
        settings, not started yet (a restart, as after a crash or a deploy)."""
        return replace(self, process=None)

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def worker_of(self, connection: http.client.HTTPConnection) -> int:
        """The process id of the worker that answers on a connection (one that has had an
        answer, so that a worker has accepted it), from Linux's /proc: the kernel gives
        each new connection to whichever worker accepts first, and a test that needs two
        workers to race keeps one connection to each."""
        assert connection.sock is not None, "the connection has not been used yet"
        client_port = connection.sock.getsockname()[1]
        inode = None
        for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
            fields = line.split()
            local, remote = fields[1].split(":")[1], fields[2].split(":")[1]
            if int(local, 16) == self.port and int(remote, 16) == client_port:
                inode = fields[9]
        assert inode is not None, f"no server socket for the connection from {client_port}"
        for fd_dir in Path("/proc").glob("[0-9]*/fd"):
            try:
                if any(os.readlink(fd) == f"socket:[{inode}]" for fd in fd_dir.iterdir()):
                    return int(fd_dir.parent.name)
            except OSError:  # not ours to look into, or gone
                continue
        raise LookupError(f"no process holds socket {inode}")

    def connections_to_workers(self, n: int, tries: int = 100) -> list[http.client.HTTPConnection]:
        """Open keep-alive connections, one answered by each of ``n`` distinct workers."""
        found: dict[int, http.client.HTTPConnection] = {}
        for _ in range(tries):
            connection = http.client.HTTPConnection("127.0.0.1", self.port, timeout=120)
            connection.request("GET", "/healthz")
            connection.getresponse().read()
            pid = self.worker_of(connection)
            if pid in found:
                connection.close()
            else:
                found[pid] = connection
            if len(found) == n:
                return list(found.values())
        for connection in found.values():
            connection.close()
        raise AssertionError(f"{tries} connections reached {len(found)} worker(s), not {n}")

    def group(self) -> list[tuple[int, str]]:
        """Every live process of the server's process group (the server, its workers and
        whatever they started: solver pools, the forkserver, the resource tracker), as
        (pid, command line), from Linux's /proc."""
        assert self.process is not None
        found = []
        for stat in Path("/proc").glob("[0-9]*/stat"):
            try:
                text = stat.read_text()
                cmdline = (stat.parent / "cmdline").read_bytes()
            except OSError:  # gone meanwhile
                continue
            # pid (comm) state ppid pgrp ...: comm may hold spaces, so split after its ")"
            state, _ppid, pgrp = text.rsplit(")", 1)[1].split()[:3]
            if int(pgrp) == self.process.pid and state != "Z":
                found.append((int(stat.parent.name), cmdline.replace(b"\0", b" ").decode()))
        return found

    def kill(self) -> None:
        """SIGKILL the whole process group: a crash, with no chance to clean up."""
        if self.process and self.process.poll() is None:
            os.killpg(self.process.pid, signal.SIGKILL)
            self.process.wait()

    def stop(self) -> None:
        if self.process and self.process.poll() is None:
            os.killpg(self.process.pid, signal.SIGTERM)
            try:
                self.process.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.kill()


class ParentPage:
    """A page of another origin that frames a URL, as MTurk frames a HIT's ExternalQuestion:
    ``/frame?src=URL&width=W&height=H`` answers a page with a header bar and the iframe
    ``#study-frame``. Serves on 127.0.0.1, so ``http://localhost:PORT`` and
    ``http://127.0.0.1:PORT`` are two origins of it."""

    def __init__(self, header_px: int = 110) -> None:
        self.header_px = header_px
        self.port = free_port()
        self.server = ThreadingHTTPServer(("127.0.0.1", self.port), self._handler())
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)

    def _handler(self) -> type[BaseHTTPRequestHandler]:
        header_px = self.header_px

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self) -> None:  # noqa: N802 (the http.server name)
                query = parse_qs(urlsplit(self.path).query)
                src = html.escape(query.get("src", ["about:blank"])[0])
                width = int(query.get("width", ["1366"])[0])
                height = int(query.get("height", ["547"])[0])
                body = (
                    "<!doctype html><html><head><meta charset='utf-8'><title>HIT</title>"
                    "<style>body{margin:0;font-family:sans-serif}"
                    f"header{{height:{header_px}px;background:#232f3e;color:#fff}}"
                    "iframe{display:block;border:0}</style></head><body>"
                    "<header>Requester's HIT</header>"
                    f"<iframe id='study-frame' name='study' src='{src}' "
                    f"width='{width}' height='{height}'></iframe></body></html>"
                ).encode()
                self.send_response(200)
                self.send_header("Content-Type", "text/html; charset=utf-8")
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, format: str, *args: object) -> None:  # noqa: A002
                pass

        return Handler

    def origin(self, host: str = "localhost") -> str:
        return f"http://{host}:{self.port}"

    def start(self) -> None:
        self.thread.start()

    def stop(self) -> None:
        self.server.shutdown()
        self.server.server_close()
