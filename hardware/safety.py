"""The safety supervisor: what may be sent to the drives, and when everything stops.

States::

    DISARMED --arm()--> ARMED --(heartbeat/TPDO stale, drive left OPERATION ENABLED)--> QUICK_STOP
        ^                 |  \\--(EMCY, drive FAULT)-----------------------------------> FAULT
        |                 \\----(estop())---------------------------------------------> ESTOP
        +----disarm() / reset() from any state

QUICK_STOP, FAULT and ESTOP are latched: every drive gets the quick stop command
(flippers hold, tracks ramp down) until ``reset()``; re-arming is explicit.
Every transition is logged and kept in ``events`` with the node and the reason.

Before anything is sent: actions that are not finite, have the wrong shape, or
leave [-1, 1] are replaced by the previous action (a hold, as in the simulator);
flipper set-points are clipped to the soft joint limits, the torque limit to the
robot's [min_torque, max_torque], track speeds to +-max_speed and ramped at
max_acceleration (what the simulator's belt motors do).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from enum import Enum

import numpy as np

from ..robot import RobotDescription
from . import protocol as p
from .config import HardwareConfig
from .devices import DriveSample, NodeHealth
from .errors import ArmingError

logger = logging.getLogger(__name__)


class SafetyState(str, Enum):
    DISARMED = "disarmed"
    ARMED = "armed"
    QUICK_STOP = "quick_stop"
    FAULT = "fault"
    ESTOP = "estop"


STOPPED = (SafetyState.QUICK_STOP, SafetyState.FAULT, SafetyState.ESTOP)


def stop_events(events: list[dict]) -> list[dict]:
    """The stops among a run's safety events (``SafetyEvent.as_dict``), in order."""
    stops = {s.value for s in STOPPED}
    return [e for e in events if e["to"] in stops]


def fault_cause(code: int) -> str:
    """A drive's error code (EMCY, TPDO2 or 0x603F) as the cause of its fault stop."""
    return f"error code 0x{code:04X}: {p.describe_error(code)}" if code else "error code 0x0000: the drive reports no error"


def stop_message(event: dict) -> str:
    """One stop event as a line: reason (cause) [node]."""
    return event["reason"] + (f" ({event['cause']})" if event.get("cause") else "") + (f" [{event['node']}]" if event["node"] else "")
_SEVERITY = {SafetyState.DISARMED: 0, SafetyState.ARMED: 0, SafetyState.QUICK_STOP: 1, SafetyState.FAULT: 2, SafetyState.ESTOP: 3}


@dataclass(frozen=True)
class SafetyEvent:
    time: float  # monotonic
    previous: SafetyState
    state: SafetyState
    reason: str
    node: str | None = None
    # Learned after the stop: a drive seen in FAULT before its error code arrived
    # (TPDO2 comes every n-th cycle, and the EMCY frame may have been lost).
    cause: str | None = None

    def as_dict(self) -> dict:
        return {"time": self.time, "from": self.previous.value, "to": self.state.value, "reason": self.reason, "node": self.node,
                "cause": self.cause}


class SafetySupervisor:
    def __init__(self, config: HardwareConfig) -> None:
        self.config = config
        self.robot: RobotDescription = config.robot
        self._state = SafetyState.DISARMED
        self._lock = threading.RLock()
        self.events: list[SafetyEvent] = []
        self.invalid_actions = 0
        self.clamped_setpoints = 0
        self.emcy_received: list[tuple[str, int, str]] = []  # (node, code, description)
        self._track_cmd = np.zeros(2)

    # -- state ------------------------------------------------------------------
    @property
    def state(self) -> SafetyState:
        return self._state

    @property
    def stopped(self) -> bool:
        return self._state in STOPPED

    @property
    def armed(self) -> bool:
        return self._state == SafetyState.ARMED

    def _transition(self, state: SafetyState, reason: str, node: str | None = None) -> None:
        previous = self._state
        if state == previous:
            return
        self._state = state
        event = SafetyEvent(time.monotonic(), previous, state, reason, node)
        self.events.append(event)
        level = logging.WARNING if state in STOPPED else logging.INFO
        logger.log(level, "safety: %s -> %s%s: %s", previous.value, state.value, f" [{node}]" if node else "", reason)

    def arm(self, problems: list[str] | None = None) -> None:
        """Allow the drives to be enabled; refused while stopped or while ``problems`` exist."""
        with self._lock:
            reasons = list(problems or [])
            if self.stopped:
                reasons.insert(0, f"latched {self._state.value} (call reset() first)")
            if reasons:
                raise ArmingError(reasons)
            self._track_cmd[:] = 0.0
            self._transition(SafetyState.ARMED, "armed")

    def disarm(self, reason: str = "disarm requested") -> None:
        with self._lock:
            if not self.stopped:
                self._transition(SafetyState.DISARMED, reason)

    def estop(self, reason: str = "e-stop") -> None:
        """Emergency stop from any thread (signal handler, e-stop input)."""
        self.trip(SafetyState.ESTOP, reason)

    def trip(self, state: SafetyState, reason: str, node: str | None = None) -> None:
        """Go to a stop state; a more severe one replaces a less severe one."""
        with self._lock:
            if _SEVERITY[state] > _SEVERITY[self._state] or (self._state not in STOPPED and state in STOPPED):
                self._transition(state, reason, node)

    def reset(self, reason: str = "reset") -> None:
        """Leave a latched stop for DISARMED (the drives' faults are reset by the controller)."""
        with self._lock:
            if self.stopped:
                self._transition(SafetyState.DISARMED, reason)

    # -- checks (every cycle) ---------------------------------------------------------
    def problems(self, now: float, health: list[NodeHealth], drives: dict[str, DriveSample], syncs: Sequence[float] | None = None) -> list[tuple[str, str]]:
        """What is wrong right now: [(node, reason)], empty when all is well.

        ``syncs``: the send times of the last SYNCs, the newest (this cycle's) last. A
        synchronous TPDO is stale when it has answered none of the last
        ``tpdo_timeout_cycles`` SYNCs it was due on before this one. Counted in SYNCs sent,
        not in wall time: a TPDO that answered the last SYNC is fresh however long the
        cycle waited for the others, and cycles the controller itself skipped (a loaded
        machine) do not age a drive's data. At the nominal rate it is the same as an age
        limit of tpdo_timeout_cycles TPDO periods (40 ms for TPDO1, 200 ms for TPDO2)."""
        ref = now if not syncs else syncs[-1]
        t = self.config.timing
        out: list[tuple[str, str]] = []
        for h in health:
            if h.problem:
                out.append((h.name, h.problem))
            age = now - h.heartbeat_time
            if age > t.heartbeat_timeout:
                out.append((h.name, f"heartbeat lost ({'never seen' if math.isinf(age) else f'{age * 1000:.0f} ms old'}, timeout {t.heartbeat_timeout * 1000:.0f} ms)"))
            elif h.nmt_state is not None and h.nmt_state != p.NMT_OPERATIONAL:
                out.append((h.name, f"NMT state 0x{h.nmt_state:02X}, not OPERATIONAL"))
            for cob, period in (h.tpdo_periods or {}).items():
                last = (h.tpdo_times or {}).get(cob, -math.inf)
                due = t.tpdo_timeout_cycles * max(1, round(period / t.period))  # SYNCs it had to answer
                since = syncs[-(due + 1)] if syncs is not None and len(syncs) > due else ref - due * t.period
                if last < since:
                    what = "never received" if math.isinf(last) else f"{(ref - last) * 1000:.0f} ms old"
                    out.append((h.name, f"TPDO 0x{cob:03X} stale ({what}; no answer to the last {due} SYNCs)"))
        for name, s in drives.items():
            if s.state == p.FAULT or s.state == p.FAULT_REACTION_ACTIVE:
                out.append((name, f"drive in {s.state}"))
        return out

    def check(self, now: float, health: list[NodeHealth], drives: dict[str, DriveSample], emcy: list[tuple[str, int, str]],
              syncs: Sequence[float] | None = None) -> list[tuple[str, str]]:
        """Act on EMCYs, faults and staleness; returns the current problems."""
        with self._lock:
            emcy_codes: dict[str, int] = {}
            for node, code, desc in emcy:
                self.emcy_received.append((node, code, desc))
                if code & 0xFF00:
                    self.trip(SafetyState.FAULT, f"EMCY 0x{code:04X} ({desc})", node)
                    emcy_codes[node] = code
                else:
                    logger.info("safety: %s cleared its error (EMCY 0x0000)", node)
            found = self.problems(now, health, drives, syncs)
            if self._state == SafetyState.ARMED and found:
                node, reason = found[0]
                faulted = [(n, r) for n, r in found if r.startswith("drive in FAULT")]
                if faulted:
                    self.trip(SafetyState.FAULT, faulted[0][1], faulted[0][0])
                else:
                    self.trip(SafetyState.QUICK_STOP, reason, node)
            self._name_fault_causes(drives, emcy_codes)
            return found

    def _name_fault_causes(self, drives: dict[str, DriveSample], emcy_codes: dict[str, int]) -> None:
        """Give a "drive in FAULT" stop the drive's error code once it is known: from an
        EMCY that came after the stop, or from the error code in TPDO2."""
        for i, event in self.causes_wanted(any_state=True):
            s = drives.get(event.node or "")
            code = emcy_codes.get(event.node or "") or (s.error_code if s is not None else 0)
            if code:
                self.name_cause(i, fault_cause(code))

    def causes_wanted(self, any_state: bool = False) -> list[tuple[int, SafetyEvent]]:
        """The stops since the last arm or reset that a drive's state caused and whose
        cause is not known yet, as (index in ``events``, event): those in FAULT only,
        unless ``any_state`` (a drive that left OPERATION ENABLED for quick stop may
        report an error code too)."""
        with self._lock:
            out = []
            for i in range(len(self.events) - 1, -1, -1):
                event = self.events[i]
                if event.state not in STOPPED:
                    break
                if event.cause is None and event.node and event.reason.startswith("drive") and (any_state or event.state == SafetyState.FAULT):
                    out.append((i, event))
            return out

    def name_cause(self, index: int, cause: str) -> None:
        """Give stop event ``index`` its cause, learned after the stop (EMCY, TPDO2 or an SDO read of 0x603F)."""
        with self._lock:
            event = self.events[index]
            if event.cause is None:
                self.events[index] = replace(event, cause=cause)
                logger.warning("safety: %s's fault: %s", event.node, cause)

    def drive_left_enabled(self, name: str, state: str) -> None:
        """An enabled drive reported another state while armed."""
        if self._state == SafetyState.ARMED:
            kind = SafetyState.FAULT if state in (p.FAULT, p.FAULT_REACTION_ACTIVE) else SafetyState.QUICK_STOP
            self.trip(kind, f"drive left OPERATION ENABLED: {state}", name)

    # -- filters (before sending) ---------------------------------------------------
    def sanitize_action(self, action: object, hold: np.ndarray) -> tuple[np.ndarray, str | None]:
        """The action to use and, if it was replaced by ``hold``, why."""
        try:
            a = np.asarray(action, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            a = None
        why = None
        if a is None or a.shape != hold.shape:
            why = f"shape {None if a is None else a.shape}, expected {hold.shape}"
        elif not np.all(np.isfinite(a)):
            why = "non-finite values"
        elif np.max(np.abs(a)) > 1.0 + self.config.safety.action_tolerance:
            why = f"out of range (max |a| = {float(np.max(np.abs(a))):.3g})"
        if why is not None:
            self.invalid_actions += 1
            if self.invalid_actions == 1 or self.invalid_actions % 100 == 0:
                logger.warning("safety: invalid action replaced by hold (%d so far): %s", self.invalid_actions, why)
            return hold.astype(np.float32).copy(), why
        return np.clip(a, -1.0, 1.0).astype(np.float32), None

    def limit_flippers(self, position: list[float] | np.ndarray, torque_limit: float) -> tuple[np.ndarray, float]:
        """Clip set-points to the soft joint limits and the torque limit to the robot's range."""
        f = self.robot.flipper
        pos = np.asarray(position, dtype=float)
        clipped = np.clip(pos, f.soft_lower_limit, f.soft_upper_limit)
        tl = min(max(torque_limit, f.min_torque), f.max_torque) if math.isfinite(torque_limit) else f.min_torque
        if np.any(clipped != pos) or tl != torque_limit or not np.all(np.isfinite(pos)):
            self.clamped_setpoints += 1
        return np.nan_to_num(clipped, nan=0.0), tl

    def limit_tracks(self, left: float, right: float, dt: float) -> np.ndarray:
        """Clip to +-max_speed and ramp at max_acceleration; returns the belt speed targets."""
        tr = self.robot.track
        want = np.clip(np.nan_to_num(np.array([left, right], dtype=float)), -tr.max_speed, tr.max_speed)
        dv = tr.max_acceleration * dt
        self._track_cmd += np.clip(want - self._track_cmd, -dv, dv)
        return self._track_cmd.copy()

    def reset_tracks(self, velocity: np.ndarray | None = None) -> None:
        self._track_cmd = np.zeros(2) if velocity is None else np.asarray(velocity, dtype=float).copy()
