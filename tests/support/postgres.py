"""A throwaway PostgreSQL server for the tests: initdb + pg_ctl in a temporary folder."""

from __future__ import annotations

import glob
import os
import pwd
import shutil
import socket
import subprocess
import tempfile
import uuid
from dataclasses import dataclass
from pathlib import Path

import psycopg


def find_bindir() -> Path | None:
    candidates = []
    pg_config = shutil.which("pg_config")
    if pg_config:
        out = subprocess.run([pg_config, "--bindir"], capture_output=True, text=True)
        candidates.append(out.stdout.strip())
    candidates += sorted(glob.glob("/usr/lib/postgresql/*/bin"), reverse=True)
    for candidate in candidates:
        if (
            candidate
            and (Path(candidate) / "initdb").exists()
            and (Path(candidate) / "postgres").exists()
        ):
            return Path(candidate)
    return None


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


@dataclass
class PostgresServer:
    bindir: Path
    datadir: Path
    port: int
    run_as: str | None

    @property
    def admin_dsn(self) -> str:
        return f"host=127.0.0.1 port={self.port} user=calib dbname=postgres"

    def url(self, database: str) -> str:
        return f"postgresql+psycopg://calib@127.0.0.1:{self.port}/{database}"

    def create_database(self) -> str:
        name = f"test_{uuid.uuid4().hex[:12]}"
        with psycopg.connect(self.admin_dsn, autocommit=True) as conn:
            conn.execute(f'CREATE DATABASE "{name}"')
        return self.url(name)

    def drop_database(self, url: str) -> None:
        name = url.rsplit("/", 1)[1]
        with psycopg.connect(self.admin_dsn, autocommit=True) as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')

    def _run(self, *args: str) -> subprocess.CompletedProcess[str]:
        command = list(args)
        if self.run_as:
            command = ["runuser", "-u", self.run_as, "--", *command]
        return subprocess.run(command, capture_output=True, text=True, check=True)

    def start(self) -> None:
        self._run(
            str(self.bindir / "initdb"),
            "-D",
            str(self.datadir),
            "-U",
            "calib",
            "--auth=trust",
            "-E",
            "UTF8",
            "--no-instructions",
        )
        self.resume()

    def resume(self) -> None:
        """Start the server on its existing data folder (after :meth:`pause`)."""
        options = (
            f"-p {self.port} -k {self.datadir} -c listen_addresses=127.0.0.1 "
            "-c fsync=off -c max_connections=300 -c shared_buffers=128MB"
        )
        self._run(
            str(self.bindir / "pg_ctl"),
            "-D",
            str(self.datadir),
            "-o",
            options,
            "-l",
            str(self.datadir / "server.log"),
            "-w",
            "-t",
            "60",
            "start",
        )

    def postmaster_pid(self) -> int:
        return int((self.datadir / "postmaster.pid").read_text().split()[0])

    def pause(self) -> None:
        """Stop the server at once, keeping its data: an outage, ended by :meth:`resume`."""
        pg_ctl = str(self.bindir / "pg_ctl")
        self._run(pg_ctl, "-D", str(self.datadir), "-m", "immediate", "-w", "stop")

    def stop(self) -> None:
        try:
            if not (self.datadir / "postmaster.pid").exists():
                return  # paused, or never started: nothing runs
            self._run(
                str(self.bindir / "pg_ctl"),
                "-D",
                str(self.datadir),
                "-m",
                "immediate",
                "-w",
                "stop",
            )
        finally:
            shutil.rmtree(self.datadir.parent, ignore_errors=True)


def start_server() -> PostgresServer:
    """Start a server, or raise LookupError saying why it cannot be started."""
    bindir = find_bindir()
    if bindir is None:
        raise LookupError("PostgreSQL server binaries (initdb, postgres) are not installed")
    run_as = None
    if os.geteuid() == 0:
        # PostgreSQL refuses to run as root.
        for user in ("postgres", "nobody"):
            try:
                pwd.getpwnam(user)
            except KeyError:
                continue
            run_as = user
            break
        else:
            raise LookupError("running as root and no unprivileged user to run PostgreSQL as")
    top = Path(tempfile.mkdtemp(prefix="calib-pg-"))
    datadir = top / "data"
    datadir.mkdir()
    if run_as:
        info = pwd.getpwnam(run_as)
        for path in (top, datadir):
            os.chown(path, info.pw_uid, info.pw_gid)
    server = PostgresServer(bindir=bindir, datadir=datadir, port=free_port(), run_as=run_as)
    try:
        server.start()
    except subprocess.CalledProcessError as exc:
        shutil.rmtree(top, ignore_errors=True)
        raise LookupError(f"PostgreSQL failed to start: {exc.stderr or exc.stdout}") from exc
    return server
