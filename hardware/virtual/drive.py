"""A virtual CiA 402 drive (CSP and CSV) that behaves like one on the bus.

State machine driven by the controlword (0x6040) with the statusword (0x6041)
to match; modes of operation 0x6060 / display 0x6061; synchronous RPDOs act on
SYNC; TPDOs sampled from the plant on SYNC; heartbeat producer and consumer;
EMCY and FAULT on

* a command outside the drive's limits: a CSP target outside the software
  position limits 0x607D or moving faster than the max profile velocity 0x607F
  since the last target received (a lost RPDO is not a jump),
  a CSV target above the max motor speed 0x6080 (EMCY 0x8612);
* enabling operation in a mode the drive does not support (EMCY 0x6320);
* the controller's heartbeat lost (consumer 0x1016; EMCY 0x8130; reaction per
  the abort connection option code 0x6007: 1 fault, 2 disable voltage, 3 quick stop);
* an injected fault (``inject_fault``), for tests.

Quick stop: flippers hold where they are, tracks ramp down at the quick stop
deceleration 0x6085.  Fault reaction and every disabled state: brake (flippers
held with the rated torque, tracks stopped).  The servo loops themselves are
the plant's (see plant.py): the drive hands it position/velocity set-points and
the torque limit 0x6072.
"""

from __future__ import annotations

import logging
import time

import numpy as np
from canopen.sdo import SdoAbortedError

from .. import protocol as p
from ..protocol import DriveUnits
from .node import ABORT_VALUE_RANGE, VirtualNode

logger = logging.getLogger(__name__)

ENABLE_WINDOW = 0.05  # rad: following-error window for the first CSP target after enabling

STATUS_BITS = {
    p.NOT_READY_TO_SWITCH_ON: 0x0000,
    p.SWITCH_ON_DISABLED: 0x0040,
    p.READY_TO_SWITCH_ON: 0x0021,
    p.SWITCHED_ON: 0x0033,
    p.OPERATION_ENABLED: 0x1037,  # bit 12: drive follows the command value
    p.QUICK_STOP_ACTIVE: 0x0017,
    p.FAULT_REACTION_ACTIVE: 0x001F,
    p.FAULT: 0x0008,
}
REMOTE = 0x0200
WARNING = 0x0080
TARGET_REACHED = 0x0400
INTERNAL_LIMIT = 0x0800

_POWERED = (p.OPERATION_ENABLED, p.QUICK_STOP_ACTIVE)


class VirtualDrive(VirtualNode):
    """One drive.  ``kind`` is "flipper" (plant flipper ``index``) or "track" (plant track ``index``)."""

    def __init__(self, name: str, node_id: int, kind: str, index: int, units: DriveUnits, period: float) -> None:
        super().__init__(name, node_id, p.DRIVE_EDS)
        if kind not in ("flipper", "track"):
            raise ValueError(f"kind must be 'flipper' or 'track', got {kind!r}")
        self.kind, self.index, self.units, self.period = kind, index, units, period
        self.state = p.NOT_READY_TO_SWITCH_ON
        self.state_times: list[tuple[float, str]] = []  # (monotonic time, state) of every change
        self.fault_code = 0
        self.faults: list[tuple[int, str, float]] = []  # (EMCY code, why, monotonic time) in order
        self._factory()
        self._reset_process()
        self.state = p.SWITCH_ON_DISABLED  # transition 1 after self-test

    # -- set-up -------------------------------------------------------------
    def _factory(self) -> None:
        """What a real drive stores in non-volatile memory: rated torque (mN m)."""
        self.node.data_store.setdefault(p.RATED_TORQUE, {})[0] = int(round(self.units.rated_torque * 1000)).to_bytes(4, "little")

    def reset_application(self) -> None:
        super().reset_application()
        self._factory()
        self._reset_process()
        self.state = p.SWITCH_ON_DISABLED

    def _reset_process(self) -> None:
        self.controlword = 0
        self.mode = 0
        self.target_position = 0
        self.target_velocity = 0
        self.max_torque = 1000
        self.position = 0.0  # SI, last sample
        self.velocity = 0.0
        self.torque = 0.0
        self._demand_pos: float | None = None  # SI set-point handed to the plant
        self._demand_vel = 0.0
        self._last_target: int | None = None
        # SYNC cycles since the last CSP target arrived: a lost RPDO leaves the drive
        # holding the old target, and the next one may then cover two cycles' motion.
        self._cycles_since_target = 1
        self._target_new = False
        self._target_time: float | None = None
        # When the SYNC being acted on arrived (its frame's time stamp): the drive's clock
        # for the jump check, not the time the virtual robot's thread got round to it.
        self.sync_timestamp: float | None = None
        self._brake_pos: float | None = None
        self._consumer_last: float | None = None
        self._consumer_lost = False
        self._limit_active = False

    def _od(self, index: int, sub: int = 0) -> int:
        return int(self.node.sdo[index][sub].raw) if sub else int(self.node.sdo[index].raw)

    # -- process data ---------------------------------------------------------
    @property
    def statusword(self) -> int:
        sw = STATUS_BITS[self.state] | REMOTE
        if self.state == p.OPERATION_ENABLED and self._limit_active:
            sw |= INTERNAL_LIMIT
        return sw

    def value(self, index: int, subindex: int) -> int:
        u = self.units
        if index == p.STATUSWORD:
            return self.statusword
        if index == p.POSITION_ACTUAL:
            return u.to_counts(self.position)
        if index == p.VELOCITY_ACTUAL:
            return u.to_counts(self.velocity)
        if index == p.TORQUE_ACTUAL:
            return max(-32768, min(32767, u.to_permille(self.torque)))
        if index == p.MODES_DISPLAY:
            return self.mode
        if index == p.ERROR_CODE:
            return self.fault_code
        if index == p.ERROR_REGISTER:
            return 0x01 if self.state == p.FAULT else 0
        return super().value(index, subindex)

    def live(self, index: int, subindex: int) -> int | None:
        if index in (p.STATUSWORD, p.POSITION_ACTUAL, p.VELOCITY_ACTUAL, p.TORQUE_ACTUAL, p.MODES_DISPLAY, p.ERROR_CODE, p.ERROR_REGISTER):
            return self.value(index, subindex)
        return None

    def store(self, index: int, subindex: int, value: int) -> None:
        if index == p.CONTROLWORD:
            self._controlword(value)
        elif index == p.TARGET_POSITION:
            self.target_position = value
            self._target_new = True
        elif index == p.TARGET_VELOCITY:
            self.target_velocity = value
        elif index == p.MAX_TORQUE:
            self.max_torque = value
        elif index == p.MODES_OF_OPERATION:
            self.mode = value
        else:
            super().store(index, subindex, value)

    def on_write(self, index: int, subindex: int, value: int) -> None:
        if index == p.MODES_OF_OPERATION:
            supported = self._od(p.SUPPORTED_DRIVE_MODES)
            if value not in p.SUPPORTED_MODES_BITS or not supported & p.SUPPORTED_MODES_BITS[p.Mode(value)]:
                raise SdoAbortedError(ABORT_VALUE_RANGE)
            self.mode = value
        elif index == p.CONTROLWORD:
            self._controlword(value)
        elif index in (p.TARGET_POSITION, p.TARGET_VELOCITY, p.MAX_TORQUE):
            self.store(index, subindex, value)
        elif index == p.CONSUMER_HEARTBEAT:
            self._consumer_last = None
            self._consumer_lost = False

    # -- state machine --------------------------------------------------------
    def _controlword(self, cw: int) -> None:
        rising_reset = bool(cw & 0x80) and not self.controlword & 0x80
        self.controlword = cw
        st = self.state
        if st == p.FAULT:
            if rising_reset:
                self._set_state(p.SWITCH_ON_DISABLED, "fault reset")
                self.fault_code = 0
                self.emcy(p.EMCY_NO_ERROR, 0)
            return
        if cw & 0x80:
            return
        disable_voltage = not cw & 0x02
        quick_stop = (cw & 0x06) == 0x02
        shutdown = (cw & 0x07) == 0x06
        switch_on = (cw & 0x0F) == 0x07
        enable = (cw & 0x0F) == 0x0F
        if st == p.SWITCH_ON_DISABLED:
            if shutdown:
                self._set_state(p.READY_TO_SWITCH_ON)
        elif st == p.READY_TO_SWITCH_ON:
            if switch_on or enable:
                self._set_state(p.SWITCHED_ON)
            elif disable_voltage or quick_stop:
                self._set_state(p.SWITCH_ON_DISABLED)
        elif st == p.SWITCHED_ON:
            if enable:
                self._enable()
            elif shutdown:
                self._set_state(p.READY_TO_SWITCH_ON)
            elif disable_voltage or quick_stop:
                self._set_state(p.SWITCH_ON_DISABLED)
        elif st == p.OPERATION_ENABLED:
            if switch_on:
                self._set_state(p.SWITCHED_ON)
            elif shutdown:
                self._set_state(p.READY_TO_SWITCH_ON)
            elif disable_voltage:
                self._set_state(p.SWITCH_ON_DISABLED)
            elif quick_stop:
                self._quick_stop()
        elif st == p.QUICK_STOP_ACTIVE:
            if enable:
                self._enable()
            elif disable_voltage:
                self._set_state(p.SWITCH_ON_DISABLED)

    def _set_state(self, state: str, why: str = "") -> None:
        if state != self.state:
            logger.debug("%s: %s -> %s %s", self.name, self.state, state, why)
            if state not in _POWERED:
                self._brake_pos = self.position
            self.state = state
            self.state_times.append((time.monotonic(), state))

    def release_brake(self) -> None:
        """The plant moved under the drive (a reset): brake and demand follow the new pose."""
        self._brake_pos = None
        if self.state in _POWERED:
            self._demand_pos = self.position

    def _enable(self) -> None:
        if self.mode not in (p.Mode.CYCLIC_SYNCHRONOUS_POSITION, p.Mode.CYCLIC_SYNCHRONOUS_VELOCITY):
            self.fault(p.EMCY_PARAMETER, f"enable operation in unsupported mode {self.mode}")
            return
        self._demand_pos = self.position
        self._demand_vel = 0.0
        self._last_target = None
        self._cycles_since_target = 1
        self._target_time = None
        self._set_state(p.OPERATION_ENABLED)

    def _quick_stop(self) -> None:
        self._demand_pos = self.position if self.kind == "flipper" else self._demand_pos
        self._set_state(p.QUICK_STOP_ACTIVE)

    def fault(self, code: int, why: str, register: int = 0x01) -> None:
        """Enter FAULT (fault reaction: brake) and send EMCY ``code``."""
        if self.state == p.FAULT:
            return
        logger.info("%s (node %d): fault 0x%04X: %s", self.name, self.node_id, code, why)
        self.faults.append((code, why, time.monotonic()))
        self.fault_code = code
        self._set_state(p.FAULT, why)
        self.emcy(code, register, why.encode()[:5])

    def inject_fault(self, code: int = p.EMCY_OVERCURRENT, why: str = "injected") -> None:
        """Test hook: the drive detects an internal error (over-current by default)."""
        self.fault(code, why)

    # -- heartbeat consumer -----------------------------------------------------
    def consumer(self) -> tuple[int, float] | None:
        """(producer node id, timeout s) from 0x1016:1, or None when off."""
        v = self._od(p.CONSUMER_HEARTBEAT, 1)
        node, ms = (v >> 16) & 0x7F, v & 0xFFFF
        return (node, ms / 1000.0) if node and ms else None

    def heartbeat_seen(self, producer: int, now: float) -> None:
        c = self.consumer()
        if c is not None and c[0] == producer:
            self._consumer_last = now
            self._consumer_lost = False

    def forgive_stall(self, seconds: float, now: float) -> None:
        """The whole process stood still for ``seconds``: that time is not counted against the producer."""
        if self._consumer_last is not None:
            self._consumer_last = min(now, self._consumer_last + seconds)

    def check_consumer(self, now: float) -> None:
        """Called periodically: act on a lost controller heartbeat (monitoring starts at the first one)."""
        c = self.consumer()
        if c is None or self._consumer_last is None or self._consumer_lost:
            return
        if now - self._consumer_last > c[1]:
            self._consumer_lost = True
            option = self._od(p.ABORT_CONNECTION)
            why = f"heartbeat of node {c[0]} lost ({(now - self._consumer_last) * 1000:.0f} ms)"
            if option == 1:
                self.fault(p.EMCY_HEARTBEAT, why, register=0x11)
            else:
                self.emcy(p.EMCY_HEARTBEAT, 0x10, b"hb")
                if option == 2:
                    self._set_state(p.SWITCH_ON_DISABLED, why)
                elif option == 3 and self.state == p.OPERATION_ENABLED:
                    self._quick_stop()

    # -- SYNC ----------------------------------------------------------------
    def setpoint(self) -> tuple[float, float, float]:
        """Act on the latched command; returns the plant set-point (position, velocity, torque limit)."""
        self.apply_latched()
        # Each RPDO is one controller cycle: two since the last SYNC mean a SYNC was lost,
        # and the newest target may cover two cycles' motion.
        targets = self.frames_per_sync
        u, dt = self.units, self.period
        rated = u.rated_torque
        self._limit_active = False
        if self.state == p.OPERATION_ENABLED:
            if self._demand_pos is None:
                self._demand_pos = self.position
            if self.mode == p.Mode.CYCLIC_SYNCHRONOUS_POSITION:
                self._csp(dt, targets)
            else:
                self._csv(dt)
            limit = u.from_permille(max(0, self.max_torque))
            if self.state == p.OPERATION_ENABLED:
                return self._demand_pos, self._demand_vel, limit
        if self.state == p.QUICK_STOP_ACTIVE:
            if self.kind == "track" or self.mode == p.Mode.CYCLIC_SYNCHRONOUS_VELOCITY:
                decel = self._od(p.QUICK_STOP_DECELERATION)
                dv = u.from_counts(decel) * dt if decel != 0xFFFFFFFF else abs(self._demand_vel)
                self._demand_vel = float(np.sign(self._demand_vel) * max(0.0, abs(self._demand_vel) - dv))
                self._demand_pos = (self._demand_pos if self._demand_pos is not None else self.position) + self._demand_vel * dt
                return self._demand_pos, self._demand_vel, rated
            return (self._demand_pos if self._demand_pos is not None else self.position), 0.0, u.from_permille(max(0, self.max_torque))
        # Not powered: the brake holds the flipper, the belt stops.
        self._demand_vel = 0.0
        if self._brake_pos is None:
            self._brake_pos = self.position
        return self._brake_pos, 0.0, rated

    def _csp(self, dt: float, targets: int = 1) -> None:
        u = self.units
        target = self.target_position
        lo, hi = self._od(p.SOFTWARE_POSITION_LIMIT, 1), self._od(p.SOFTWARE_POSITION_LIMIT, 2)
        if not lo <= target <= hi:
            self.fault(p.EMCY_REFERENCE_LIMIT, f"target position {target} outside [{lo}, {hi}]")
            return
        previous = self._last_target if self._last_target is not None else u.to_counts(self._demand_pos or 0.0)
        vmax = self._od(p.MAX_PROFILE_VELOCITY)
        # The first target after enabling is measured against the actual position, which
        # carries encoder noise: it may lie anywhere inside the following-error window.
        slack = 2 if self._last_target is not None else u.to_counts(ENABLE_WINDOW)
        if not self._target_new and self._last_target is not None:
            self._cycles_since_target += 1  # no set-point this cycle: hold the last one
        else:
            # The speed limit applies to the motion since the last target received;
            # SYNCs can be lost too, so the drive's clock also counts the cycles.
            # Counted three ways, the largest wins: SYNCs without a target (lost RPDOs),
            # targets between two SYNCs (a lost SYNC), and the drive's clock (several lost).
            now = self.sync_timestamp if self.sync_timestamp is not None else time.monotonic()
            cycles = max(self._cycles_since_target, targets)
            if self._target_time is not None:
                cycles = max(cycles, round((now - self._target_time) / dt))
            self._target_time = now
            if vmax != 0xFFFFFFFF and abs(target - previous) > 1.5 * vmax * dt * cycles + slack:
                self.fault(p.EMCY_REFERENCE_LIMIT, f"target position jumps {target - previous} counts in {cycles} cycle(s)")
                return
            self._cycles_since_target = 1
        self._target_new = False
        self._last_target = target
        pos = u.from_counts(target)
        self._demand_vel = (pos - self._demand_pos) / dt if self._demand_pos is not None else 0.0
        self._demand_pos = pos

    def _csv(self, dt: float) -> None:
        u = self.units
        v = self.target_velocity
        vmax = self._od(p.MAX_MOTOR_SPEED)
        if vmax != 0xFFFFFFFF and abs(v) > vmax:
            self.fault(p.EMCY_REFERENCE_LIMIT, f"target velocity {v} above max motor speed {vmax}")
            return
        self._demand_vel = u.from_counts(v)
        self._demand_pos = (self._demand_pos if self._demand_pos is not None else self.position) + self._demand_vel * dt

    def sample(self, position: float, velocity: float, torque: float) -> None:
        """SYNC: the measured values the TPDOs will carry."""
        self.position, self.velocity, self.torque = float(position), float(velocity), float(torque)
