"""Real PostgreSQL and Redis servers in temporary directories, on loopback, for the tests and the
bench (`BackingPostgres`, `BackingRedis`). Each finds its binaries (Debian's postgresql package
keeps them in /usr/lib/postgresql/N/bin, off PATH) or says why it cannot (`missing()`), so a test
can skip with that reason. Nothing is persisted beyond the object's life: Redis runs with
--save '' and no append-only file, PostgreSQL's data directory is removed at stop.
"""

from __future__ import annotations

import glob
import os
import pwd
import shutil
import signal
import socket
import subprocess
import tempfile
import time


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _pg_bin(name: str) -> str | None:
    found = shutil.which(name)
    if found:
        return found
    versions = sorted(glob.glob(f"/usr/lib/postgresql/*/bin/{name}"))
    return versions[-1] if versions else None


def _wait_port(port: int, proc: subprocess.Popen, timeout: float, what: str) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"{what} exited with {proc.returncode}")
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                return
        except OSError:
            time.sleep(0.05)
    raise RuntimeError(f"{what} did not listen on port {port} within {timeout:g} s")


class _Served:
    """A server started by `with`: stopped and its directory removed on the way out."""

    def start(self, timeout: float = 20.0):
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self):
        try:
            return self.start()
        except BaseException:  # a server that did not come up is not left running
            self.close()
            raise

    def __exit__(self, *exc):
        self.close()


class BackingPostgres(_Served):
    """initdb + postgres in a temporary directory, trust auth on 127.0.0.1:port. PostgreSQL
    refuses to run as root: as root it runs as the `postgres` user (Debian's package makes it)
    or `nobody`."""

    def __init__(self, port: int | None = None):
        self.port = port or free_port()
        self.url = f"postgresql://twister@127.0.0.1:{self.port}/postgres"
        self.proc: subprocess.Popen | None = None
        self.dir: str | None = None

    @staticmethod
    def missing() -> str | None:
        for name in ("initdb", "postgres"):
            if _pg_bin(name) is None:
                return f"PostgreSQL's {name} is not installed (Debian: apt-get install postgresql)"
        return None

    def _user(self):
        if os.getuid() != 0:
            return None
        for name in ("postgres", "nobody"):
            try:
                return pwd.getpwnam(name)
            except KeyError:
                continue
        raise RuntimeError("running as root and no unprivileged user to run PostgreSQL as")

    def _popen(self, args, **kw):
        user = self._user()
        extra = {} if user is None else {"user": user.pw_uid, "group": user.pw_gid, "extra_groups": []}
        return subprocess.Popen(args, cwd=self.dir, start_new_session=True, **extra, **kw)

    def init(self) -> None:
        self.dir = tempfile.mkdtemp(prefix="twister-pg-")
        user = self._user()
        if user is not None:
            os.chown(self.dir, user.pw_uid, user.pw_gid)
        p = self._popen(
            [
                _pg_bin("initdb"),
                "-D",
                f"{self.dir}/data",
                "-U",
                "twister",
                "--auth=trust",
                "-E",
                "UTF8",
                "--no-sync",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
        )
        out = p.communicate(timeout=120)[0]
        if p.returncode != 0:
            raise RuntimeError(f"initdb failed: {out.decode(errors='replace')[-2000:]}")

    def start(self, timeout: float = 60.0) -> BackingPostgres:
        if self.dir is None:
            self.init()
        self.log = open(f"{self.dir}/postgres.log", "ab")
        self.proc = self._popen(
            [
                _pg_bin("postgres"),
                "-D",
                f"{self.dir}/data",
                "-p",
                str(self.port),
                "-c",
                "listen_addresses=127.0.0.1",
                "-c",
                f"unix_socket_directories={self.dir}",
                "-c",
                "fsync=off",
                "-c",
                "max_connections=200",
            ],
            stdout=self.log,
            stderr=subprocess.STDOUT,
        )
        _wait_port(self.port, self.proc, timeout, "postgres")
        self._wait_ready(timeout)
        return self

    def _wait_ready(self, timeout: float) -> None:
        import psycopg  # the scale extra: only a PostgreSQL/Redis deployment loads it

        deadline = time.time() + timeout
        while True:
            try:
                psycopg.connect(self.url, connect_timeout=2).close()
                return
            except psycopg.OperationalError:  # "the database system is starting up"
                if time.time() > deadline:
                    raise
                time.sleep(0.1)

    def stop(self, fast: bool = True) -> None:
        """Stop the server (SIGINT: PostgreSQL's fast shutdown, clients disconnected)."""
        if self.proc and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT if fast else signal.SIGTERM)
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(10)
        self.proc = None

    def pause(self) -> None:
        """SIGSTOP the server and its backends (each in a session of its own): connections
        are still accepted and acknowledged by the kernel, nothing answers, as in a network
        partition. `resume()` undoes it."""
        self._signal_all(signal.SIGSTOP)

    def resume(self) -> None:
        self._signal_all(signal.SIGCONT)

    def _signal_all(self, sig) -> None:
        import psutil  # test and bench fixtures only

        root = psutil.Process(self.proc.pid)  # type: ignore[union-attr]  # started by start()
        for p in (root, *root.children(recursive=True)):
            try:
                p.send_signal(sig)
            except psutil.NoSuchProcess:
                pass

    def restart(self) -> None:
        self.stop()
        self.log.close()
        self.start()

    def close(self) -> None:
        self.stop()
        if self.dir:
            shutil.rmtree(self.dir, ignore_errors=True)


class BackingRedis(_Served):
    """redis-server on 127.0.0.1:port, nothing saved to disk."""

    def __init__(self, port: int | None = None):
        self.port = port or free_port()
        self.url = f"redis://127.0.0.1:{self.port}/0"
        self.proc: subprocess.Popen | None = None

    @staticmethod
    def missing() -> str | None:
        if shutil.which("redis-server") is None:
            return "redis-server is not installed (Debian: apt-get install redis-server)"
        return None

    def start(self, timeout: float = 20.0) -> BackingRedis:
        self.dir = tempfile.mkdtemp(prefix="twister-redis-")
        self.proc = subprocess.Popen(
            [
                "redis-server",
                "--port",
                str(self.port),
                "--bind",
                "127.0.0.1",
                "--save",
                "",
                "--appendonly",
                "no",
                "--dir",
                self.dir,
                "--logfile",
                f"{self.dir}/redis.log",
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        _wait_port(self.port, self.proc, timeout, "redis-server")
        return self

    def close(self) -> None:
        if self.proc and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        shutil.rmtree(getattr(self, "dir", ""), ignore_errors=True)
