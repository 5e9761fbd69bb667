"""Child-process helpers shared by the SITL fault tests: the real plant process on its own, and /proc liveness."""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import IO

REPO = Path(__file__).resolve().parent.parent
STARTUP_TIMEOUT_S = 300.0  # a cold numba cache compiles the plant's kernel in the child


def read_until(stream: IO[str], fragment: str, timeout: float) -> float | None:
    """Read a child's pipe line by line until a line holds `fragment`; the monotonic time it came, or None at
    the timeout or the end of the stream (a child that died).

    Reads the file descriptor a byte at a time, never the text wrapper: a buffered readline could pull later
    lines into the wrapper's buffer, where select() no longer sees them (the wait would then last until the
    child next writes), and nothing past the matched line is consumed, so communicate() still gets the rest.
    """
    fd = stream.fileno()
    deadline = time.monotonic() + timeout
    line = bytearray()
    while (left := deadline - time.monotonic()) > 0:
        ready, _, _ = select.select([fd], [], [], left)
        if not ready:
            return None
        byte = os.read(fd, 1)
        if not byte:
            return None
        if byte != b"\n":
            line += byte
            continue
        if fragment in line.decode(errors="replace"):
            return time.monotonic()
        line.clear()
    return None


def cpu_seconds(pid: int) -> float:
    """User plus system CPU time of a process so far (Linux /proc): unlike a rate over wall time, what other load
    on the machine barely changes."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime, stime (fields 14, 15)


def alive(pid: int) -> bool:
    """Running (not gone, not a zombie)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


class PlantProcess:
    """`python -m sitl_plant.server` with stdout/stderr in files of `log_dir`; `port` once it listens."""

    def __init__(self, log_dir: Path, *extra: str, port: int = 0, name: str = "plant") -> None:
        log_dir.mkdir(parents=True, exist_ok=True)
        self.stdout_path = log_dir / f"{name}.stdout"
        self.stderr_path = log_dir / f"{name}.stderr"
        args = [sys.executable, "-m", "sitl_plant.server", "--port", str(port), "--sensors", "perfect"]
        args += ["--log-dir", str(log_dir), *extra]
        with self.stdout_path.open("w") as out, self.stderr_path.open("w") as err:
            env = dict(os.environ, PYTHONUNBUFFERED="1")
            self.proc = subprocess.Popen(args, cwd=REPO, stdout=out, stderr=err, env=env, start_new_session=True)
        self.port = self._wait_listening()

    def _wait_listening(self) -> int:
        end = time.monotonic() + STARTUP_TIMEOUT_S
        while time.monotonic() < end:
            for line in self.stdout_path.read_text().splitlines():
                if " listening on tcp:" in line:
                    return int(line.rsplit(":", 1)[1])
            assert self.proc.poll() is None, f"plant exited: {self.stderr_path.read_text()[-3000:]}"
            time.sleep(0.05)
        raise AssertionError(f"plant did not listen: {self.stderr_path.read_text()[-3000:]}")

    def kill(self) -> float:
        """SIGKILL; returns the time.monotonic() of the kill."""
        os.kill(self.proc.pid, signal.SIGKILL)
        killed = time.monotonic()
        self.proc.wait(10)
        return killed

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        return self.proc.returncode

    def stderr(self) -> str:
        return self.stderr_path.read_text()
