"""The virtual robot in a process of its own (``flipper virtual-robot``), started, watched
and stopped from this one: what the demo, the split benchmark, the soak and the
crash-fault scenarios use.

The robot serves its bus on 127.0.0.1 at a free port; ``url`` is the channel a
controller opens with ``interface = "remote"``.  ``status()`` reads its ``GET /status``
(drives, episode, frames per connection); ``final_status()`` the file it writes when
it ends.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path
from types import TracebackType
from typing import Any

from ..hardware.config import HardwareConfig


class RobotProcessError(RuntimeError):
    """The robot process did not come up, or ended unexpectedly; the message quotes its output."""


def config_overrides(config: HardwareConfig) -> dict[str, Any]:
    """The timing and node settings a robot process must share with its controller."""
    t, n = config.timing, config.nodes
    return {"timing": {"cycle_hz": t.cycle_hz, "control_hz": t.control_hz, "heartbeat_period": t.heartbeat_period,
                       "heartbeat_timeout": t.heartbeat_timeout},
            "nodes": {"flippers": list(n.flippers), "tracks": list(n.tracks), "imu": n.imu, "controller": n.controller}}


class RobotProcess:
    """``flipper virtual-robot`` as a child process; ``args`` are its extra options
    (``--plant sim --seed 3`` ...)."""

    START_TIMEOUT = 60.0  # s: imports (and the simulator) on a loaded machine

    def __init__(self, *args: str, config: HardwareConfig | None = None, rt_priority: int = 0, workdir: str | Path | None = None) -> None:
        self.args = list(args)
        self.config = config
        self.rt_priority = rt_priority
        self._tmp = tempfile.TemporaryDirectory(prefix="flipper_robot_") if workdir is None else None
        self.dir = Path(workdir if workdir is not None else self._tmp.name)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.port_file = self.dir / "robot.url"
        self.status_file = self.dir / "robot_status.json"
        self.output = self.dir / "robot.log"
        self.proc: subprocess.Popen | None = None
        self.url = ""

    @property
    def pid(self) -> int:
        assert self.proc is not None
        return self.proc.pid

    def start(self) -> "RobotProcess":
        for f in (self.port_file, self.status_file):
            f.unlink(missing_ok=True)
        cmd = [sys.executable, "-m", "flipperctl.tools.hardware_commands", "virtual-robot", "--port", "0",
               "--port-file", str(self.port_file), "--status-file", str(self.status_file), *self.args]
        if self.config is not None:
            cfg_file = self.dir / "robot_config.json"
            cfg_file.write_text(json.dumps(config_overrides(self.config)))
            cmd += ["--config", str(cfg_file)]
        if self.rt_priority:
            cmd += ["--rt-priority", str(self.rt_priority)]
        self._out = open(self.output, "wb")
        self.proc = subprocess.Popen(cmd, stdout=self._out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        deadline = time.monotonic() + self.START_TIMEOUT
        while not self.port_file.exists():
            if self.proc.poll() is not None:
                raise RobotProcessError(f"the virtual robot exited at start (code {self.proc.returncode}): {self.tail()}")
            if time.monotonic() > deadline:
                self.stop()
                raise RobotProcessError(f"the virtual robot did not serve within {self.START_TIMEOUT:.0f} s: {self.tail()}")
            time.sleep(0.05)
        self.url = self.port_file.read_text().strip()
        return self

    def tail(self, chars: int = 1500) -> str:
        try:
            return self.output.read_bytes()[-chars:].decode(errors="replace")
        except OSError:
            return ""

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def status(self, timeout: float = 2.0) -> dict[str, Any]:
        """The robot's GET /status (raises OSError when it does not answer)."""
        http = self.url.replace("ws://", "http://").rstrip("/") + "/status"
        with urllib.request.urlopen(http, timeout=timeout) as r:  # noqa: S310 - a loopback URL (hardware.remote checks it)
            return json.loads(r.read())

    def signal(self, sig: int) -> None:
        if self.alive():
            os.kill(self.pid, sig)

    def wait(self, timeout: float) -> int | None:
        assert self.proc is not None
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            return None

    def final_status(self) -> dict[str, Any] | None:
        try:
            return json.loads(self.status_file.read_text())
        except (OSError, ValueError):
            return None

    def stop(self, timeout: float = 10.0) -> int | None:
        """SIGTERM (after SIGCONT, should it be stopped), then SIGKILL after ``timeout`` s."""
        if self.proc is None:
            return None
        if self.alive():
            self.signal(signal.SIGCONT)
            self.signal(signal.SIGTERM)
            if self.wait(timeout) is None:
                self.signal(signal.SIGKILL)
                self.wait(5.0)
        self._out.close()
        return self.proc.returncode

    def __enter__(self) -> "RobotProcess":
        return self.start()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.stop()

    def cleanup(self) -> None:
        if self._tmp is not None:
            self._tmp.cleanup()


def rss_bytes(pid: int) -> int:
    """Resident set size of process ``pid`` (Linux /proc)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    raise OSError(f"no VmRSS for process {pid}")
