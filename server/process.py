"""A real `twister serve` in a subprocess (its own process group), for the tests that need real
concurrency or a kill -9, and for the service benchmark."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class LiveServer:
    def __init__(
        self, db, workers: int = 2, port: int | None = None, log_path=None, options: list[str] | tuple = ()
    ):
        """`options`: more `twister serve` arguments, e.g. ["--header-timeout", "2"]."""
        self.db, self.workers, self.options = str(db), workers, list(options)
        self.port = port or free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.proc: subprocess.Popen | None = None
        self.log_path = log_path

    def start(self, timeout: float = 60.0) -> LiveServer:
        env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
        self.log = open(self.log_path or self.db + f".{self.port}.log", "ab")
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "server.cli",
                "serve",
                "--port",
                str(self.port),
                "--db",
                self.db,
                "--workers",
                str(self.workers),
                "--log-level",
                "warning",
                *self.options,
            ],
            cwd=ROOT,
            env=env,
            stdout=self.log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        deadline = time.time() + timeout
        while time.time() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited with {self.proc.returncode}; see {self.log.name}")
            try:
                with urllib.request.urlopen(self.url + "/healthz", timeout=1.0) as resp:
                    if resp.status == 200:
                        return self
            except OSError:
                pass
            time.sleep(0.1)
        raise RuntimeError("server did not start")

    def kill9(self) -> None:
        """SIGKILL the whole process group (server and its workers), as a crash would."""
        os.killpg(self.proc.pid, signal.SIGKILL)  # type: ignore[union-attr]  # started by start()
        self.proc.wait(10)  # type: ignore[union-attr]  # started by start()

    def stop(self) -> None:
        if self.proc and self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.kill9()
        self.log.close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()


class LiveWorker:
    """A real `twister worker` (Celery, prefork) in its own process group."""

    def __init__(
        self, db: str, broker: str, concurrency: int = 1, log_path=None, options: list[str] | tuple = ()
    ):
        self.db, self.broker, self.concurrency = db, broker, concurrency
        self.log_path, self.options = log_path, list(options)
        self.proc: subprocess.Popen | None = None

    def start(self) -> LiveWorker:
        env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
        self.log = open(self.log_path or os.devnull, "ab")
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "server.cli",
                "worker",
                "--db",
                self.db,
                "--broker",
                self.broker,
                "--concurrency",
                str(self.concurrency),
                "--log-level",
                "info",
                *self.options,
            ],
            cwd=ROOT,
            env=env,
            stdout=self.log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        return self

    def children(self) -> list[int]:
        """The pids of its pool processes (those computing turns)."""
        import psutil  # tests and benches only

        # started by start()
        return [p.pid for p in psutil.Process(self.proc.pid).children()]  # type: ignore[union-attr]

    def stop(self) -> None:
        if self.proc and self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(10)
        if getattr(self, "log", None):
            self.log.close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()
