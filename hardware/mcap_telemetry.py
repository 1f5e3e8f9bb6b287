"""The deploy loop's telemetry as MCAP (Foxglove's schemas): what TelemetryWriter writes for ``.mcap``.

Each cycle's record (FlipperController._record) becomes one message on each of /imu,
/joint_states, /flipper_command, /estimate and /tf (onboard.mcap_channels), stamped with the
cycle's time on the wall clock.  /safety (foxglove.Log) gets a line at every change of the
safety state, of a drive's CiA 402 state and at every replaced action, and, while the file is
open, every warning the hardware layer logs (the reasons for stops, EMCYs, bus errors).

Two things come from outside the cycle record:

- the CAN frames: a CAN log named with :func:`include_can_log` before the controller opens the
  telemetry file is read back onto /can when both are closed, each frame at its own time (the
  log is finished before the telemetry file closes: FlipperController._close), so the loop
  pays nothing for them beyond the CAN log itself;
- the pose and the scene: :func:`recording` returns the writer of a file being written, so a
  caller that knows the robot's pose (the simulator) can add it.  Without one, world -> base_link
  is the IMU's roll and pitch at the origin, so the 3D panel still shows the robot's attitude.
"""

from __future__ import annotations

import contextlib
import logging
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..onboard.mcap_channels import McapRecorder, quat_from_rpy
from ..robot import FLIPPER_NAMES, TRACK_NAMES

__all__ = ["McapTelemetryWriter", "can_log_for", "include_can_log", "recording"]

_DRIVES = (*FLIPPER_NAMES, *TRACK_NAMES)


@dataclass
class _Extras:
    can_log: Path | None = None
    imu_pose: bool = True


_lock = threading.Lock()
_pending: dict[Path, _Extras] = {}
_open: dict[Path, "McapTelemetryWriter"] = {}


def _key(path: str | Path) -> Path:
    return Path(path).resolve()


def include_can_log(telemetry: str | Path, can_log: str | Path | None = None, *, imu_pose: bool = True) -> None:
    """Before the telemetry file ``telemetry`` is opened: put the frames of ``can_log`` (any
    python-can log format) into it when it closes; ``imu_pose=False`` leaves world -> base_link
    to the caller (see :func:`recording`)."""
    with _lock:
        _pending[_key(telemetry)] = _Extras(Path(can_log) if can_log is not None else None, imu_pose)


@contextlib.contextmanager
def can_log_for(telemetry: str | Path | None, can_log: str | Path | None) -> Iterator[Path | None]:
    """The CAN log a run should write so that an MCAP ``telemetry`` holds its frames: ``can_log``
    itself, or, without one, a scratch log removed after the run.  Other telemetry formats (or
    none) leave ``can_log`` as it is.  Use around the run: ``with can_log_for(tel, log) as log: ...``"""
    if telemetry is None or Path(telemetry).suffix.lower() != ".mcap":
        yield Path(can_log) if can_log is not None else None
        return
    with contextlib.ExitStack() as stack:
        if can_log is None:
            can_log = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="flipper_frames_"))) / "frames.blf"
        include_can_log(telemetry, can_log)
        try:
            yield Path(can_log)
        finally:
            with _lock:
                _pending.pop(_key(telemetry), None)  # unused if the run never opened the file


def recording(path: str | Path) -> "McapTelemetryWriter | None":
    """The writer now writing ``path``, if any (to add the pose, the scene, frames)."""
    with _lock:
        return _open.get(_key(path))


class _LogTap(logging.Handler):
    """The hardware layer's log lines, while a file is open, onto /safety at their own time."""

    def __init__(self, writer: "McapTelemetryWriter") -> None:
        super().__init__(logging.INFO)
        self.writer = writer

    def emit(self, record: logging.LogRecord) -> None:
        level = "error" if record.levelno >= logging.ERROR else "warning" if record.levelno >= logging.WARNING else "info"
        try:
            self.writer.recorder.log(record.created, level, record.getMessage(), name=record.name)
        except Exception:  # noqa: BLE001 - a log line must never break the loop
            self.handleError(record)


class McapTelemetryWriter:
    """TelemetryWriter's backend for ``.mcap``: ``write(record)`` per cycle, ``close()`` at the end."""

    def __init__(self, path: str | Path, *, compression: str | None = "zstd") -> None:
        self.path = Path(path)
        key = _key(path)
        with _lock:
            self.extras = _pending.pop(key, None) or _Extras()
        self.recorder = McapRecorder(self.path, metadata={"source": "flipperctl deploy loop", "clock": "wall clock, cycle reading time"},
                                     compression=compression)
        self.records = 0
        self._t0: float | None = None  # wall-clock time of the controller's t = 0
        self.first_time: float | None = None  # wall-clock time of the first record
        self._safety: str | None = None
        self._drive_states: list[str] | None = None
        self._scene_sent = False
        self._tap = _LogTap(self)
        self._logger = logging.getLogger(__package__)  # flipperctl.hardware
        self._logger.addHandler(self._tap)
        with _lock:
            _open[key] = self

    def wall_time(self, t: float) -> float:
        """Wall-clock time of the controller time ``t`` (records are stamped on the wall clock, as CAN frames are)."""
        if self._t0 is None:
            self._t0 = time.time() - t
        return self._t0 + t

    def write(self, record: dict[str, Any]) -> None:
        r = self.recorder
        t = self.wall_time(float(record["t"]))
        if not self._scene_sent:  # the robot model, once; a caller may add the course
            r.scene(t)
            self._scene_sent = True
            self.first_time = t
        gyro, accel, rpy = record["gyro"], record["accel"], record["rpy"]
        r.imu(t, gyro, accel, rpy)
        attitude = ((0.0, 0.0, 0.0), quat_from_rpy(float(rpy[0]), float(rpy[1]), 0.0)) if self.extras.imu_pose else None
        r.joints(t, record["q"], record["dq"], record["tau"], record.get("track_position"), record.get("track_velocity"), attitude)
        r.command(t, record["q_setpoint"], record["q_target"], record["torque_limit"], record.get("track_command"),
                  record.get("action"), bool(record.get("policy_step", False)))
        r.estimate(t, record["roll_estimate"], record["pitch_estimate"], record.get("forward_speed_estimate"))
        safety = record.get("safety")
        if safety != self._safety:
            if self._safety is not None:
                r.log(t, "info" if safety in ("armed", "disarmed") else "warning", f"safety: {self._safety} -> {safety}", name="safety_state")
            self._safety = safety
        if record.get("invalid_action"):
            r.log(t, "warning", f"invalid action replaced: {record['invalid_action']}", name="safety_state")
        states = str(record.get("drive_states", "")).split("|")
        if states != self._drive_states:
            if self._drive_states is not None and len(states) == len(_DRIVES) == len(self._drive_states):
                changed = [f"{n}: {a} -> {b}" for n, a, b in zip(_DRIVES, self._drive_states, states) if a != b]
                r.log(t, "info", "drives: " + ", ".join(changed), name="drive_state")
            self._drive_states = states
        self.records += 1

    def _read_can_log(self) -> None:
        import can

        path = self.extras.can_log
        if path is None:
            return
        if not path.exists():
            self.recorder.log(time.time(), "warning", f"CAN log {path} not found: no /can frames", name="telemetry")
            return
        self.recorder.can_frames(can.LogReader(str(path)))

    @property
    def can_frames(self) -> int:
        return self.recorder.frames

    def close(self) -> None:
        if self.recorder.closed:
            return
        self._logger.removeHandler(self._tap)
        with _lock:
            if _open.get(_key(self.path)) is self:
                del _open[_key(self.path)]
        try:
            self._read_can_log()
        finally:
            self.recorder.close()
