"""`LocalServer`: a `uav-env-server` child process, the embedded default when no address is given.

The binary is found through, in order: the `UAV_ENV_SERVER` environment variable, the
`uav-env-server` script of the running interpreter's environment (`sysconfig.get_path("scripts")`,
where `pip install "uav-env[server]"` puts the wheel's binary; then the user scheme's scripts
directory, for `pip install --user` outside a virtual environment), `uav-env-server` on PATH, and
the Cargo workspace containing this file (`target/release`, then `target/debug`, searching
upward). The server is started on `127.0.0.1` with `--port 0`; it prints one JSON line
`{"listening": "127.0.0.1:54321", "version": "0.1.0"}` on stdout once bound, which gives the
address. Its log (stderr) is kept in a temporary file so a failed start can quote it. It runs
with `--exit-on-stdin-eof` on a pipe this process holds, so it never outlives its parent.
"""

from __future__ import annotations

import json
import os
import selectors
import shutil
import signal
import site
import subprocess
import sys
import sysconfig
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

from .errors import ServerUnavailable

#: Name of the server binary.
BINARY_NAME = "uav-env-server"
#: Environment variable naming the server binary explicitly.
BINARY_ENV = "UAV_ENV_SERVER"


def _executable(path: Path) -> bool:
    return path.is_file() and os.access(path, os.X_OK)


def _scripts_dirs() -> list[Path]:
    """The scripts directories of the running interpreter's installs: its environment's, then,
    outside a virtual environment with user site-packages enabled, the user scheme's."""
    dirs = []
    scripts = sysconfig.get_path("scripts")
    if scripts:
        dirs.append(Path(scripts))
    if sys.prefix == sys.base_prefix and site.ENABLE_USER_SITE:
        try:
            user = sysconfig.get_path("scripts", sysconfig.get_preferred_scheme("user"))
        except (KeyError, AttributeError):  # no user scheme on this platform or Python
            user = None
        if user and Path(user) not in dirs:
            dirs.append(Path(user))
    return dirs


def find_server_binary() -> Path:
    """Locates `uav-env-server` (see the module docstring); raises FileNotFoundError if absent."""
    explicit = os.environ.get(BINARY_ENV)
    if explicit:
        path = Path(explicit)
        if not _executable(path):
            raise FileNotFoundError(f"{BINARY_ENV}={explicit} is not an executable file")
        return path
    tried = []
    for scripts in _scripts_dirs():
        candidate = scripts / BINARY_NAME
        tried.append(str(candidate))
        if _executable(candidate):
            return candidate
    on_path = shutil.which(BINARY_NAME)
    if on_path:
        return Path(on_path)
    tried.append(f"{BINARY_NAME} on PATH ({os.environ.get('PATH', '')})")
    for parent in Path(__file__).resolve().parents:
        if (parent / "Cargo.toml").is_file() and (parent / "target").is_dir():
            for profile in ("release", "debug"):
                candidate = parent / "target" / profile / BINARY_NAME
                tried.append(str(candidate))
                if _executable(candidate):
                    return candidate
    raise FileNotFoundError(
        f"cannot find {BINARY_NAME}: set {BINARY_ENV}, install it with "
        f'`pip install "uav-env[server]"`, put it on PATH, or build it with '
        f"`cargo build --release -p uav-env-server` (looked for {', '.join(tried)})"
    )


class LocalServer:
    """A `uav-env-server` child process serving on a free local port.

    Use it as a context manager (or call `close()`); `address` is "127.0.0.1:PORT".

        with LocalServer() as server:
            env = VectorClient(server.address)
    """

    def __init__(
        self,
        binary: str | os.PathLike[str] | None = None,
        *,
        args: Sequence[str] = (),
        start_timeout: float = 30.0,
        stop_timeout: float = 10.0,
    ) -> None:
        self.binary = Path(binary) if binary is not None else find_server_binary()
        self.stop_timeout = stop_timeout
        self._log = tempfile.TemporaryFile(prefix="uav-env-server-", suffix=".log")
        # The server holds the read end of a pipe on stdin and shuts down when it ends: this
        # process keeps the write end, so a parent that dies any way (SIGKILL included, e.g. a
        # training rank torchrun restarts) takes its server with it instead of leaving it behind.
        self._process: subprocess.Popen[bytes] | None = subprocess.Popen(
            [str(self.binary), "--host", "127.0.0.1", "--port", "0", "--exit-on-stdin-eof", *args],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._log,
        )
        try:
            announcement = self._read_announcement(start_timeout)
        except BaseException:
            self.close()
            raise
        #: "host:port" the server listens on.
        self.address: str = announcement["listening"]
        #: The server's version string as it announced it.
        self.version: str = announcement.get("version", "")
        #: "host:port" of its Prometheus endpoint (`/metrics`) when started with --metrics-port.
        self.metrics_address: str | None = announcement.get("metrics")

    def _read_announcement(self, timeout: float) -> dict:
        process = self._process
        assert process is not None and process.stdout is not None
        deadline = time.monotonic() + timeout
        line = b""
        with selectors.DefaultSelector() as selector:
            selector.register(process.stdout, selectors.EVENT_READ)
            while not line.endswith(b"\n"):
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise ServerUnavailable(
                        message=f"{self.binary} did not announce its address within {timeout} s"
                        f"{self._log_tail()}"
                    )
                if not selector.select(remaining):
                    continue
                chunk = os.read(process.stdout.fileno(), 4096)
                if not chunk:
                    process.wait(timeout=self.stop_timeout)
                    raise ServerUnavailable(
                        message=f"{self.binary} exited with code {process.returncode} before "
                        f"announcing its address{self._log_tail()}"
                    )
                line += chunk
        try:
            announcement = json.loads(line.split(b"\n", 1)[0])
            announcement["listening"]
        except (ValueError, KeyError, TypeError) as e:
            raise ServerUnavailable(
                message=f"unexpected first line from {self.binary}: {line!r}"
            ) from e
        return announcement

    def _log_tail(self, limit: int = 2000) -> str:
        self._log.seek(0)
        text = self._log.read().decode(errors="replace")[-limit:]
        return f"; its log ends with:\n{text}" if text else ""

    @property
    def running(self) -> bool:
        """True while the child process is alive."""
        return self._process is not None and self._process.poll() is None

    @property
    def pid(self) -> int | None:
        """Process id of the server, or None once stopped."""
        return self._process.pid if self._process is not None else None

    def log(self) -> str:
        """Everything the server has written to stderr so far ("" once closed)."""
        if self._log.closed:
            return ""
        self._log.seek(0)
        return self._log.read().decode(errors="replace")

    def close(self) -> None:
        """Stops the server: SIGTERM (it drains in-flight calls), SIGKILL after stop_timeout."""
        process, self._process = self._process, None
        if process is None:
            return
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)
            try:
                process.wait(timeout=self.stop_timeout)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        for pipe in (process.stdin, process.stdout):
            if pipe is not None:
                pipe.close()
        self._log.close()

    def __enter__(self) -> LocalServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass

    def __repr__(self) -> str:
        state = "running" if self.running else "stopped"
        return f"LocalServer({getattr(self, 'address', '?')}, {state})"
