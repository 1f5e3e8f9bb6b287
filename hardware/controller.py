"""The flipper controller: a ros2_control-like lifecycle around one fixed-rate cycle.

Lifecycle::

    configure()   bus up, NMT pre-operational, SDO set-up of every node (modes,
                  limits, heartbeats, PDO mapping), controller heartbeat on, NMT start
    activate()    wait for fresh TPDOs and heartbeats, arm the supervisor, walk the
                  drives to OPERATION ENABLED
    run()/step()  the cycle, at timing.cycle_hz
    deactivate()  tracks ramp to zero, flippers hold, drives disabled
    cleanup()     NMT pre-operational, heartbeats off, bus down

One cycle, PDOs only (never an SDO), as ros2_control's controller manager runs
read -> update -> write.  (After a stop for a drive in FAULT whose cause neither an
EMCY nor TPDO2 told, a thread beside the cycle reads the drive's error code 0x603F by
SDO: FaultCauseReads.)::

    read()         SYNC, wait for the TPDOs it triggers, the drives and the IMU into a
                   CycleSample (with the EMCYs since the last cycle)
    update()       the safety decision (SafetySupervisor) on that sample and the Command
                   it allows: set-points from the jerk-limited trajectory
                   (onboard.FlipperTrajectory) towards the policy's targets, within the
                   safety limits, or hold and stop
    write()        the Command as RPDOs
    step_policy()  every n-th cycle: estimate (onboard.StateEstimator), observe
                   (onboard.ObservationBuilder) and hand the observation to the policy;
                   a finished answer becomes the trajectory's targets

The policy step follows write() so that it never sits between the TPDOs and the
RPDOs: its targets shape the set-points from the next cycle on.  The policy runs
beside the cycle, in a process of its own (timing.policy_runner;
policy.ProcessPolicyRunner), and the cycle waits up to timing.policy_wait for its
answer; a policy that takes longer than a control period delays its targets and
skips control steps (counted), never the cycle.  In lockstep (``realtime=False``)
the policy runs inside the cycle.  The policy is anything that implements
``flipperctl.policies.runtime.interface.Policy``; the controller uses nothing else
of it.

Usage::

    with FlipperController(config, policy) as ctl:   # configure + activate
        report = ctl.run(duration=10.0)
"""

from __future__ import annotations

import gc
import logging
import threading
import time
from collections import deque
from enum import Enum
from pathlib import Path
from types import TracebackType
from typing import Any

import can
import numpy as np

from ..onboard.estimation import StateEstimator
from ..onboard.operator import HeadingHoldOperator, Operator
from ..onboard.state import EstimatedState, SensorReading
from ..onboard.trajectory import FlipperTrajectory
from ..robot import FLIPPER_NAMES, TRACK_NAMES
from . import protocol as p
from .canbus import CanRecorder, FrameMonitor, GuardedListener, ReceptionGuard, RxStats, open_bus
from .config import HardwareConfig
from .cycle import Command, CycleSample, PolicyStep
from .devices import Device, DriveSample, Imu, Drive
from .errors import BringUpError, BusError, HardwareConfigError, LifecycleError
from .network import ControllerNetwork, CycleSync
from .perception import FlatPerception, NoPerception, PerceptionSource
from ..policies.runtime.interface import Policy
from ..policies.runtime.simple import HoldPolicy
from .policy import PolicyRunner, ProcessPolicyRunner, make_policy_runner
from .safety import STOPPED, SafetyState, SafetySupervisor, fault_cause
from .telemetry import TelemetryWriter
from .timing import RateScheduler, TimingStats

__all__ = ["FlipperController", "Lifecycle"]

logger = logging.getLogger(__name__)

# A drive seen in FAULT with no EMCY and no error code in TPDO2 yet (both frames may have
# been lost): its error code 0x603F is read by SDO, beside the cycle, in tries this long,
# for at most this long in all. Half the frames lost each way lets one try in four through:
# 40 tries leave one stop in 10^5 without its cause.
CAUSE_TRY_TIMEOUT = 0.05  # s per SDO try (a drive answers in a few ms)
CAUSE_PATIENCE = 2.0  # s for all tries of one read


class FaultCauseReads:
    """SDO reads of the error code 0x603F of drives whose fault stop has no cause yet,
    each in a thread of its own so that the cycle never waits for an SDO answer; the
    cycle picks the finished ones up (``finished``) and names the stop's cause."""

    def __init__(self, try_timeout: float = CAUSE_TRY_TIMEOUT, patience: float = CAUSE_PATIENCE) -> None:
        self.try_timeout, self.patience = try_timeout, patience
        self._lock = threading.Lock()
        self._started: set[int] = set()  # stop event indices asked for
        self._done: list[tuple[int, str, int | None]] = []  # (event index, drive, code or None when no answer)
        self._threads: list[threading.Thread] = []
        self._closed = threading.Event()
        self.records: list[dict[str, Any]] = []  # one per read, for the report

    def request(self, index: int, drive: Drive) -> None:
        """Read ``drive``'s error code for stop event ``index`` (once per event)."""
        with self._lock:
            if index in self._started or self._closed.is_set():
                return
            self._started.add(index)
        t = threading.Thread(target=self._read, args=(index, drive), name=f"fault-cause {drive.name}", daemon=True)
        self._threads.append(t)
        t.start()

    def _read(self, index: int, drive: Drive) -> None:
        sdo = drive.node.sdo
        started = time.monotonic()
        tries, code, error = 0, None, ""
        # Short tries, each one request (configure's and clean-up's SDOs keep timing.sdo_timeout).
        saved = sdo.RESPONSE_TIMEOUT, sdo.MAX_RETRIES
        sdo.RESPONSE_TIMEOUT, sdo.MAX_RETRIES = self.try_timeout, 1
        try:
            while not self._closed.is_set() and time.monotonic() - started < self.patience:
                tries += 1
                try:
                    data = sdo.upload(p.ERROR_CODE, 0)
                    code = int.from_bytes(data[:2], "little")
                    break
                except Exception as exc:  # noqa: BLE001 - a lost request or answer: try again
                    error = f"{type(exc).__name__}: {exc}"
        finally:
            sdo.RESPONSE_TIMEOUT, sdo.MAX_RETRIES = saved
        record = {"node": drive.name, "code": None if code is None else f"0x{code:04X}", "tries": tries,
                  "seconds": time.monotonic() - started, "error": "" if code is not None else error}
        with self._lock:
            self._done.append((index, drive.name, code))
            self.records.append(record)
        if code is None:
            logger.warning("%s: no answer to the SDO read of its error code 0x603F (%d tries): %s", drive.name, tries, error)

    def finished(self) -> list[tuple[int, str, int | None]]:
        with self._lock:
            done, self._done = self._done, []
        return done

    def pending(self) -> bool:
        return any(t.is_alive() for t in self._threads)

    def close(self, timeout: float = 1.0) -> None:
        """Stop reading (before other SDO traffic, such as clean-up's, goes to the drives)."""
        self._closed.set()
        end = time.monotonic() + timeout
        for t in self._threads:
            t.join(max(0.0, end - time.monotonic()))


class Lifecycle(str, Enum):
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    FINALIZED = "finalized"


class FlipperController:
    """See the module docstring.  ``policy`` defaults to :class:`HoldPolicy`;
    ``speed`` is the operator's forward speed (m/s, heading hold as in the
    simulator), unless ``operator`` (an excitation routine's, say) drives the
    tracks; ``realtime=False`` runs cycles back to back (lockstep tests)."""

    def __init__(
        self,
        config: HardwareConfig | None = None,
        policy: Policy | None = None,
        *,
        perception: PerceptionSource | None = None,
        speed: float = 0.0,
        heading_gain: float = 2.0,
        operator: Operator | None = None,
        can_log: str | Path | None = None,
        telemetry: str | Path | None = None,
        realtime: bool = True,
    ) -> None:
        self.config = config = (config or HardwareConfig()).validate()
        self.robot = config.robot
        self.policy: Policy = policy if policy is not None else HoldPolicy(config.timing.control_hz)
        if not isinstance(self.policy, Policy):
            raise TypeError(f"{type(self.policy).__name__} is not a policy: it lacks part of flipperctl.policies.runtime.interface.Policy "
                            "(subclass it for the default heightmap, observation layout and action mapping)")
        t = config.timing
        control_hz = float(self.policy.control_hz)
        ratio = t.cycle_hz / control_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise HardwareConfigError("timing.cycle_hz", f"{t.cycle_hz} Hz is no integer multiple of the policy's control rate {control_hz} Hz")
        self.decimation = int(round(ratio))
        self.control_dt = 1.0 / control_hz
        # The observation layout and action scaling the policy was trained with, on this robot.
        self.mapping = self.policy.action_mapping(self.robot)
        self.builder = self.policy.observation_builder(self.robot)
        self.perception = perception or (NoPerception() if self.policy.blind else FlatPerception(self.policy.heightmap_spec, self.robot))
        self.estimator = StateEstimator(self.control_dt, self.robot)
        self.trajectory = FlipperTrajectory(t.period, self.robot)
        self.operator: Operator = operator if operator is not None else HeadingHoldOperator(speed, heading_gain, robot=self.robot)
        self.supervisor = SafetySupervisor(config)
        self.fault_causes = FaultCauseReads(min(CAUSE_TRY_TIMEOUT, t.sdo_timeout))
        self.realtime = realtime
        # Made at configure() (a policy process starts with the bus), kept after clean-up for its counts.
        self._runner: PolicyRunner | ProcessPolicyRunner | None = None
        self._arm_count = 0  # tags policy calls: an answer from before a stop is never used after it
        self.can_log_path = Path(can_log) if can_log else None
        self.telemetry_path = Path(telemetry) if telemetry else None
        self.lifecycle = Lifecycle.UNCONFIGURED
        self.timing = TimingStats(t.period)
        self._gc_frozen = False
        self._gc_started: float | None = None
        self.stats = RxStats()
        self.cycle_index = 0
        self.policy_steps = 0  # observations handed to the policy
        self.policy_answers = 0  # of their answers, those mapped to targets
        self.perception_missing = 0
        self.reading = SensorReading()
        self.estimate = EstimatedState()
        self.action = np.zeros(self.mapping.size, dtype=np.float32)
        self.last_observation: np.ndarray | None = None
        self.torque_limit = self.robot.flipper.max_torque
        self.torque_limit_sent = self.torque_limit
        self.setpoint = np.zeros(4)
        self.track_command = np.zeros(2)
        self._track_request: tuple[float, float] = (0.0, 0.0)  # track speeds of the operator at the last answer
        self.network: ControllerNetwork | None = None
        self.drives: dict[str, Drive] = {}
        self.imu: Imu | None = None
        self._sync = CycleSync()
        self._recorder: CanRecorder | None = None
        self._telemetry: TelemetryWriter | None = None
        self._heartbeat_task: Any = None
        self._heartbeat_started = 0.0
        self._guard: ReceptionGuard | None = None
        self._policy_running = False
        self._enabled: set[str] = set()
        self._hold: np.ndarray | None = None
        self._fault_reset_phase = 0
        self._t0 = time.monotonic()
        # Send times of the last SYNCs (TPDO staleness counts SYNCs; 240 is the largest synchronous transmission type).
        self._syncs: deque[float] = deque(maxlen=config.timing.tpdo_timeout_cycles * 240 + 1)

    # -- devices --------------------------------------------------------------
    @property
    def devices(self) -> list[Device]:
        return [*self.drives.values(), *([self.imu] if self.imu else [])]

    # -- lifecycle --------------------------------------------------------------
    def _set_lifecycle(self, state: Lifecycle) -> None:
        if state != self.lifecycle:
            logger.info("lifecycle: %s -> %s", self.lifecycle.value, state.value)
            self.lifecycle = state

    def _require(self, *states: Lifecycle) -> None:
        if self.lifecycle not in states:
            raise LifecycleError(f"controller is {self.lifecycle.value}; this needs {' or '.join(s.value for s in states)}")

    def configure(self) -> None:
        """Bus up and every node set up by SDO; ends with the nodes OPERATIONAL."""
        self._require(Lifecycle.UNCONFIGURED)
        cfg = self.config
        if cfg.timing.freeze_gc:
            gc.freeze()  # see timing.freeze_gc
            self._gc_frozen = True
        gc.callbacks.append(self._on_gc)  # _close removes it (configure runs once, from UNCONFIGURED)
        self._runner = make_policy_runner(self.policy, cfg.timing.policy_runner if self.realtime else "cycle", cfg.timing.policy_nice)
        self.drives, self.imu = {}, None
        own = cfg.bus.receive_own_messages or self.can_log_path is not None
        bus = open_bus(cfg.bus, own)
        net = ControllerNetwork(bus, self.stats, count_tx=not own)
        net.NOTIFIER_CYCLE = 0.05  # bounded shutdown
        self.network = net
        canopen_rx = net.listeners[0]
        monitor = FrameMonitor(self.stats, canopen_rx.on_message_received)
        self._guard = ReceptionGuard(self.stats)
        listeners: list[can.Listener] = []
        try:
            if self.can_log_path is not None:
                self._recorder = CanRecorder(self.can_log_path)
                listeners.append(GuardedListener(self._recorder, "can-log", self.stats))
            listeners += [GuardedListener(monitor, "frame-monitor", self.stats), self._guard]
            net.listeners = listeners
            n = cfg.nodes
            for name, nid in zip(FLIPPER_NAMES, n.flippers):
                self.drives[name] = Drive(net, name, nid, "flipper", cfg)
            for name, nid in zip(TRACK_NAMES, n.tracks):
                self.drives[name] = Drive(net, name, nid, "track", cfg)
            self.imu = Imu(net, "imu", n.imu, cfg)
            for dev in self.devices:
                monitor.expect_node(dev.node_id)
            net.connect()
            self._guard.notifier = net.notifier
            net.nmt.state = "PRE-OPERATIONAL"
            for dev in self.devices:
                dev.configure()
                for cob in dev.health.tpdo_periods or {}:
                    layout_size = self._tpdo_size(dev, cob)
                    monitor.expect(cob, layout_size)
                dev.on_tpdo(self._sync.arrived)
            self._sync.expected = frozenset(c for dev in self.devices for c in dev.required_tpdos())
            period = cfg.timing.heartbeat_period
            msg = can.Message(arbitration_id=p.HEARTBEAT_BASE + n.controller, data=[p.NMT_OPERATIONAL], is_extended_id=False)
            self._heartbeat_task = self._start_heartbeat(bus, msg, period)
            self._heartbeat_started = time.monotonic()
            started = time.monotonic()
            net.nmt.state = "OPERATIONAL"
            self._wait_operational(started)
        except BaseException:
            self._close()
            raise
        if self.telemetry_path is not None:
            self._telemetry = TelemetryWriter(self.telemetry_path)
        self._set_lifecycle(Lifecycle.INACTIVE)
        logger.info("configured %d nodes on %s/%s", len(self.devices), cfg.bus.interface, cfg.bus.channel)

    def _start_heartbeat(self, bus: can.BusABC, msg: can.Message, period: float) -> Any:
        """The controller's heartbeat.  python-can's thread-based cyclic task stops for
        good at the first failed send unless given ``on_error``; a transient error must
        not silence our heartbeat (the drives would fault), so keep going and count."""
        if type(bus)._send_periodic_internal is not can.BusABC._send_periodic_internal:
            return bus.send_periodic(msg, period)  # the interface's own (e.g. socketcan BCM, in the kernel)

        def on_error(exc: Exception) -> bool:
            self.stats.send_errors += 1
            if self.stats.send_errors == 1 or self.stats.send_errors % 100 == 0:
                logger.error("heartbeat send failed (%d send errors so far): %s", self.stats.send_errors, exc)
            return True

        if not hasattr(bus, "_lock_send_periodic"):
            bus._lock_send_periodic = threading.Lock()  # type: ignore[attr-defined]
        return can.broadcastmanager.ThreadBasedCyclicSendTask(bus, bus._lock_send_periodic, msg, period, on_error=on_error)  # type: ignore[attr-defined]

    @staticmethod
    def _tpdo_size(dev: Device, cob: int) -> int:
        number = p.TPDO_BASE.index(cob - dev.node_id) + 1
        return dev.node.tpdo[number].length // 8  # type: ignore[attr-defined]

    def _wait_operational(self, since: float) -> None:
        deadline = since + self.config.timing.bring_up_timeout
        while True:
            pending = [d for d in self.devices if not (d.health.nmt_state == p.NMT_OPERATIONAL and d.health.heartbeat_time > since)]
            if not pending:
                return
            if time.monotonic() > deadline:
                raise BringUpError("no OPERATIONAL heartbeat from " + ", ".join(f"{d.name} (node {d.node_id}, NMT {d.health.nmt_state})" for d in pending), tuple(d.name for d in pending))
            time.sleep(0.005)

    def activate(self) -> None:
        """Wait until every node is fresh, then arm and enable the drives."""
        self._require(Lifecycle.INACTIVE)
        deadline = time.monotonic() + self.config.timing.bring_up_timeout
        while True:
            self._cycle()
            found = self.supervisor.problems(time.monotonic(), [d.health for d in self.devices], self._samples(), self._syncs)
            if not found:
                break
            if time.monotonic() > deadline:
                raise BringUpError("not ready to activate: " + "; ".join(f"{n}: {r}" for n, r in found), tuple(n for n, _ in found))
            self._pace()
        self.arm()
        self._set_lifecycle(Lifecycle.ACTIVE)

    def arm(self) -> None:
        """Arm the supervisor and enable every drive, starting from the measured state."""
        self._require(Lifecycle.INACTIVE, Lifecycle.ACTIVE)
        r = self.reading
        self.trajectory.reset(r.flipper_position)
        self.setpoint = np.asarray(r.flipper_position, dtype=float).copy()
        self.estimate = self.estimator.reset(r)
        spec = self.mapping.spec
        self.torque_limit = self.robot.flipper.max_torque
        self.action = self.mapping.to_action(np.clip(r.flipper_position, spec.target_low, spec.target_high), self.torque_limit)
        self.supervisor.reset_tracks()
        self._enabled.clear()
        self._hold = None
        found = self.supervisor.problems(time.monotonic(), [d.health for d in self.devices], self._samples(), self._syncs)
        self.supervisor.arm([f"{n}: {why}" for n, why in found])
        deadline = time.monotonic() + self.config.timing.bring_up_timeout
        while len(self._enabled) < len(self.drives):
            self._cycle()
            if self.supervisor.stopped:
                ev = self.supervisor.events[-1]
                raise BringUpError(f"stopped while enabling: {ev.node}: {ev.reason}", (ev.node or "",))
            if time.monotonic() > deadline:
                states = {n: d.sample.state for n, d in self.drives.items() if n not in self._enabled}
                self.supervisor.disarm("enable timed out")
                raise BringUpError("drives did not reach OPERATION ENABLED: " + ", ".join(f"{n}: {s}" for n, s in states.items()), tuple(states))
            self._pace()
        self.cycle_index = 0
        self._arm_count += 1
        self._policy_running = True

    def disarm(self, reason: str = "disarm requested") -> None:
        """Controlled stop: tracks ramp to zero, flippers hold, then voltage off."""
        self._require(Lifecycle.ACTIVE, Lifecycle.INACTIVE)
        if self.supervisor.armed:
            self._policy_running = False
            hold_until = time.monotonic() + self.config.safety.stop_hold_time
            while time.monotonic() < hold_until or np.any(np.abs(self.track_command) > 1e-6):
                self._cycle()
                self._pace()
                if not self.supervisor.armed:
                    break
        elif self.supervisor.stopped:
            # Latched stop: let the quick stop finish (and a read of a drive's error code
            # name the stop's cause), then take the voltage off.
            hold_until = time.monotonic() + self.config.safety.stop_hold_time
            cause_until = time.monotonic() + self.fault_causes.patience + 0.1
            while time.monotonic() < hold_until or (self.fault_causes.pending() and time.monotonic() < cause_until):
                self._cycle()
                self._pace()
                if not self.realtime and time.monotonic() >= hold_until:
                    time.sleep(0.002)  # back to back, cycles would only spin while the read waits
            if self.fault_causes.records:
                self._cycle()  # picks up the last read's answer
            self.supervisor.reset(f"{reason} after {self.supervisor.state.value}")
        self.supervisor.disarm(reason)
        self._policy_running = False
        deadline = time.monotonic() + self.config.timing.bring_up_timeout
        stale = self.config.timing.tpdo_timeout_cycles * self.config.timing.period
        while any(d.sample.state not in (p.SWITCH_ON_DISABLED, p.FAULT) and time.monotonic() - d.sample.time < stale for d in self.drives.values()):
            self._cycle()
            self._pace()
            if time.monotonic() > deadline:
                logger.warning("drives did not all reach SWITCH ON DISABLED: %s", {n: d.sample.state for n, d in self.drives.items()})
                break

    def reset_faults(self) -> None:
        """Fault-reset every drive (rising edge of bit 7) and leave a latched stop for DISARMED."""
        self._require(Lifecycle.ACTIVE, Lifecycle.INACTIVE)
        self.supervisor.reset("reset_faults")
        self._policy_running = False
        for phase in (1, 2):
            self._fault_reset_phase = phase
            self._cycle()
            self._pace()
        self._fault_reset_phase = 0
        for d in self.devices:
            d.emcy.clear()
        for _ in range(3):
            self._cycle()
            self._pace()

    def deactivate(self) -> None:
        self._require(Lifecycle.ACTIVE)
        self.disarm("deactivate")
        self._set_lifecycle(Lifecycle.INACTIVE)

    def cleanup(self) -> None:
        """Nodes back to PRE-OPERATIONAL with their heartbeats off; bus down."""
        if self.lifecycle == Lifecycle.ACTIVE:
            try:
                self.deactivate()
            except Exception as exc:  # noqa: BLE001 - cleanup must go on
                logger.error("deactivate failed during cleanup: %s", exc)
        self.fault_causes.close()
        if self.network is not None and self.lifecycle == Lifecycle.INACTIVE:
            try:
                self.network.nmt.state = "PRE-OPERATIONAL"
                for dev in self.devices:
                    dev.unconfigure()  # type: ignore[attr-defined]
            except Exception as exc:  # noqa: BLE001
                logger.warning("could not unconfigure every node: %s", exc)
        self._close()
        self._set_lifecycle(Lifecycle.FINALIZED)

    def _on_gc(self, phase: str, info: dict[str, int]) -> None:
        """gc.callbacks hook: every collection's pause goes into the timing report."""
        if phase == "start":
            self._gc_started = time.perf_counter()
        elif self._gc_started is not None:
            self.timing.gc_pauses.append(time.perf_counter() - self._gc_started)
            self._gc_started = None

    def _close(self) -> None:
        if self._on_gc in gc.callbacks:
            gc.callbacks.remove(self._on_gc)
        if self._gc_frozen:
            gc.unfreeze()  # back to the oldest generation, collected as usual
            self._gc_frozen = False
        if self._runner is not None:
            self._runner.close()
        if self._heartbeat_task is not None:
            self._heartbeat_task.stop()
            self._heartbeat_task = None
        if self.network is not None:
            net, self.network = self.network, None
            time.sleep(0.02)  # let the last answers arrive and be logged
            try:
                net.disconnect()
            except Exception as exc:  # noqa: BLE001
                logger.warning("CAN disconnect: %s", exc)
        if self._telemetry is not None:
            self._telemetry.close()
            self._telemetry = None

    def __enter__(self) -> "FlipperController":
        try:
            self.configure()
            self.activate()
        except BaseException:
            self.cleanup()
            raise
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.cleanup()

    # -- run ----------------------------------------------------------------------
    def estop(self, reason: str = "e-stop") -> None:
        """Emergency stop, from any thread: every drive gets quick stop from the next cycle on."""
        self.supervisor.estop(reason)

    def step(self) -> None:
        """One cycle (no waiting; ``run`` keeps the rate)."""
        self._require(Lifecycle.ACTIVE)
        self._cycle()

    def run(self, duration: float | None = None, cycles: int | None = None, stop: threading.Event | None = None) -> dict[str, Any]:
        """Cycle at the configured rate (back to back if not ``realtime``) for
        ``duration`` seconds or ``cycles`` cycles or until ``stop`` is set;
        returns the report (timing, bus, safety)."""
        self._require(Lifecycle.ACTIVE)
        if duration is None and cycles is None and stop is None:
            raise ValueError("give duration, cycles or stop")
        period = self.config.timing.period
        n_max = cycles if cycles is not None else (int(round(duration / period)) if duration is not None else None)
        self.timing = TimingStats(period)
        counts0 = self._frame_counts()
        sched = RateScheduler(period, self.config.timing.spin)
        started = time.perf_counter()
        n = 0
        while (n_max is None or n < n_max) and not (stop is not None and stop.is_set()):
            if self.realtime:
                woke = sched.wait()
                self.timing.lateness.append(woke - sched.next)
            self._cycle()
            n += 1
            if self.realtime:
                sched.advance()
        self.timing.overruns, self.timing.skipped = sched.overruns, sched.skipped
        return self.report(time.perf_counter() - started, counts0)

    def _pace(self) -> None:
        if self.realtime:
            time.sleep(self.config.timing.period)

    # -- the cycle: read -> update -> write, then the policy -------------------------
    def _samples(self) -> dict[str, DriveSample]:
        return {n: d.sample for n, d in self.drives.items()}

    def _cycle(self) -> None:
        sample = self.read()
        command = self.update(sample)
        self.write(command)
        self.timing.compute.append(time.perf_counter() - sample.started)
        self.timing.starts.append(sample.started)
        step = self.step_policy(sample.reading, command.safety)
        if self._telemetry is not None:
            self._record(sample, step)
        self.cycle_index += 1

    def read(self) -> CycleSample:
        """SYNC, wait for the TPDOs it triggers, and read them and the EMCYs since the last cycle."""
        net = self.network
        if net is None:
            raise LifecycleError("not configured")
        t = self.config.timing
        started = time.perf_counter()
        self._sync.begin(time.time())
        self._syncs.append(time.monotonic())
        try:
            net.sync.transmit()
        except BusError as exc:
            self.supervisor.trip(SafetyState.QUICK_STOP, f"SYNC not sent: {exc}")
        # Back to back (lockstep tests) there is no deadline to keep: wait for the
        # TPDOs long enough that a busy machine cannot change the outcome.
        if not self._sync.wait(t.tpdo_wait if self.realtime else max(t.tpdo_wait, 0.1)):
            self.timing.tpdo_timeouts += 1
        now = time.monotonic()
        drives = {n: d.read() for n, d in self.drives.items()}
        assert self.imu is not None
        gyro, accel, rpy = self.imu.read()
        fl = [drives[n] for n in FLIPPER_NAMES]
        tr = [drives[n] for n in TRACK_NAMES]
        self.reading = SensorReading(
            time=now - self._t0, gyro=gyro, accel=accel, orientation_rpy=rpy,
            flipper_position=np.array([s.position for s in fl]), flipper_velocity=np.array([s.velocity for s in fl]),
            flipper_torque=np.array([s.torque for s in fl]),
            track_position=np.array([s.position for s in tr]), track_velocity=np.array([s.velocity for s in tr]),
            track_torque=np.array([s.torque for s in tr]),
        )
        emcy = []
        for d in self.devices:
            while d.emcy:
                e = d.emcy.popleft()
                emcy.append((d.name, e.code, p.describe_error(e.code)))
        return CycleSample(started, now, drives, self.reading, emcy)

    def update(self, sample: CycleSample) -> Command:
        """The safety decision on ``sample`` and the command it allows: while armed, set-points
        towards the policy's targets; otherwise the flippers hold and the tracks stop."""
        sup = self.supervisor
        sup.check(sample.monotonic, [d.health for d in self.devices], sample.drives, sample.emcy, self._syncs)
        for name in list(self._enabled):
            if sample.drives[name].state != p.OPERATION_ENABLED:
                sup.drive_left_enabled(name, sample.drives[name].state)
        self._learn_fault_causes()
        state = sup.state
        command = self._armed_command(sample) if state == SafetyState.ARMED else self._stopped_command(sample, state)
        self.setpoint, self.torque_limit_sent, self.track_command = command.flipper_setpoint, command.torque_limit, command.track_command
        return command

    def _learn_fault_causes(self) -> None:
        """Name the causes the SDO reads found; start a read for each drive-fault stop whose
        cause neither an EMCY nor TPDO2 has told (the supervisor names those itself)."""
        sup = self.supervisor
        for index, _, code in self.fault_causes.finished():
            if code is not None:
                sup.name_cause(index, fault_cause(code))
        for index, event in sup.causes_wanted():
            drive = self.drives.get(event.node or "")
            if drive is not None:
                self.fault_causes.request(index, drive)

    def _armed_command(self, sample: CycleSample) -> Command:
        sup, period = self.supervisor, self.config.timing.period
        self._hold = None
        if self._policy_running:
            pos, _ = self.trajectory.step()
            tracks = sup.limit_tracks(*self._track_request, period)
        else:
            # Enabling: until a drive reports OPERATION ENABLED its set-point follows its
            # measured position (a sagging flipper would otherwise meet a stale target at
            # enable), through the jerk-limited generator: a noisy encoder never makes
            # the CSP target jump faster than the flipper may move.
            target = self.trajectory.target.copy()
            for i, name in enumerate(FLIPPER_NAMES):
                if name not in self._enabled:
                    target[i] = sample.reading.flipper_position[i]
            self.trajectory.set_target(target)
            pos, _ = self.trajectory.step()
            pos = np.asarray(pos)
            tracks = sup.limit_tracks(0.0, 0.0, period)
        setpoint, torque_limit = sup.limit_flippers(pos, self.torque_limit)
        cws = {}
        for name, s in sample.drives.items():
            cws[name] = p.controlword_towards(s.state, p.OPERATION_ENABLED)
            if s.state == p.OPERATION_ENABLED:
                self._enabled.add(name)
        return Command(SafetyState.ARMED, cws, setpoint, torque_limit, tracks)

    def _stopped_command(self, sample: CycleSample, state: SafetyState) -> Command:
        """Flippers hold where they were when the robot stopped being armed; tracks at zero;
        the drives in quick stop while a stop is latched, else voltage off (and, in the
        second phase of reset_faults, a fault reset for each drive in FAULT)."""
        self._policy_running = False
        self._enabled.clear()
        if self._hold is None:
            self._hold = sample.reading.flipper_position.copy()
            self.supervisor.reset_tracks()
            self.trajectory.reset(self._hold)
        setpoint, torque_limit = self.supervisor.limit_flippers(self._hold, self.torque_limit)
        if state in STOPPED and self._fault_reset_phase == 0:
            cws = {n: int(p.Controlword.QUICK_STOP) for n in sample.drives}
        else:
            cws = {n: int(p.Controlword.DISABLE_VOLTAGE) for n in sample.drives}
            if self._fault_reset_phase == 2:
                cws = {n: int(p.Controlword.FAULT_RESET) if s.state == p.FAULT else cws[n] for n, s in sample.drives.items()}
        return Command(state, cws, setpoint, torque_limit, np.zeros(2))

    def write(self, command: Command) -> None:
        """The RPDOs: every drive's controlword and set-point (the flippers' with the torque limit)."""
        name = ""
        try:
            for i, name in enumerate(FLIPPER_NAMES):
                self.drives[name].write(command.controlwords[name], float(command.flipper_setpoint[i]), command.torque_limit)
            for i, name in enumerate(TRACK_NAMES):
                self.drives[name].write(command.controlwords[name], float(command.track_command[i]))
        except BusError as exc:  # the drives will see our heartbeat go, too; keep trying
            self.supervisor.trip(SafetyState.QUICK_STOP, f"RPDO not sent: {exc}", name)
        sent = time.time()
        if self._sync.last_rx > 0:
            self.timing.latency.append(sent - self._sync.last_rx)

    def step_policy(self, reading: SensorReading, safety: SafetyState) -> PolicyStep:
        """While armed: every n-th cycle, estimate, observe and hand the observation to the
        policy; every cycle, map a finished answer to new trajectory targets.

        It runs after write(), off the TPDO-to-RPDO path: its targets shape the set-points
        from the next cycle's update() on (one cycle of latency, inside the simulator's
        randomised 0-40 ms), or later if the policy is slow."""
        armed = self._policy_running and safety == SafetyState.ARMED
        due = armed and self.cycle_index % self.decimation == 0
        invalid = None
        if due:
            invalid = self._observe(reading)
            if invalid is None and self._runner is not None:
                # A fast policy answers within timing.policy_wait and is used from the next
                # cycle on, as if it ran here; a slower one is picked up by a later cycle.
                self._runner.wait(self.config.timing.policy_wait if self.realtime else None)
        if armed:
            invalid = invalid or self._apply_policy_answer()
        return PolicyStep(due, invalid)

    def _observe(self, r: SensorReading) -> str | None:
        """Estimate, observe and hand the observation to the policy; returns why
        there is no new action this step, if it is known now."""
        self.estimate = est = self.estimator.update(r)
        heightmap = None
        if not self.builder.blind:
            heightmap = self.perception.heightmap()
            if heightmap is None:
                self.perception_missing += 1
                return "no heightmap"
        obs = self.builder.build(est, self.operator.speed, self.action, heightmap)
        self.last_observation = obs
        assert self._runner is not None
        # False while the last call still runs: the runner counts the overrun, the targets hold.
        if self._runner.submit(obs, (self._arm_count, float(r.orientation_rpy[2]))):
            self.policy_steps += 1
        return None

    def _apply_policy_answer(self) -> str | None:
        """Map a finished policy call to trajectory targets; returns the reason an
        action was replaced (supervisor.sanitize_action), if it was."""
        answer = self._runner.take() if self._runner is not None else None
        if answer is None:
            return None
        (arm_count, yaw), raw, seconds = answer
        self.timing.policy.append(seconds)
        if arm_count != self._arm_count:
            return None  # asked before a stop; the robot has been re-armed since
        action, invalid = self.supervisor.sanitize_action(raw, self.action)
        cmd = self.mapping.to_command(action)
        self.trajectory.set_target(cmd.targets)
        self.torque_limit = cmd.torque_limit
        self.action = action
        self._track_request = self.operator.track_speeds(yaw)
        self.policy_answers += 1
        return invalid

    def _record(self, sample: CycleSample, step: PolicyStep) -> None:
        r, samples = sample.reading, sample.drives
        assert self._telemetry is not None
        self._telemetry.write({
            "t": r.time, "cycle": self.cycle_index, "safety": self.supervisor.state.value,
            "drive_states": "|".join(samples[n].state for n in (*FLIPPER_NAMES, *TRACK_NAMES)),
            "q": r.flipper_position, "dq": r.flipper_velocity, "tau": r.flipper_torque,
            "q_setpoint": self.setpoint, "q_target": self.trajectory.target, "torque_limit": self.torque_limit_sent,
            "track_position": r.track_position, "track_velocity": r.track_velocity, "track_torque": r.track_torque, "track_command": self.track_command,
            "gyro": r.gyro, "accel": r.accel, "rpy": r.orientation_rpy,
            "roll_estimate": self.estimate.roll, "pitch_estimate": self.estimate.pitch,
            "action": self.action, "policy_step": step.due, "invalid_action": step.invalid or "",
            "latency_ms": (self.timing.latency[-1] * 1e3) if self.timing.latency else float("nan"),
        })

    # -- report ---------------------------------------------------------------------
    def _frame_counts(self) -> tuple[dict[int, int], float]:
        counts = dict(self.stats.dlc)
        if self.network is not None:
            for k, v in self.network.tx_dlc.items():
                counts[k] = counts.get(k, 0) + v
        return counts, time.monotonic()

    def bus_report(self, counts0: tuple[dict[int, int], float] | None = None) -> dict[str, Any]:
        """Frames and estimated load of a 1 Mbit/s (or the configured) bus since ``counts0``."""
        counts, t1 = self._frame_counts()
        base, t0 = counts0 if counts0 is not None else ({}, self._heartbeat_started)
        diff = {k: v - base.get(k, 0) for k, v in counts.items() if v - base.get(k, 0)}
        duration = t1 - t0
        if self.network is not None and self.network.count_tx:
            # Our own heartbeat goes out through python-can's cyclic task, not canopen: add it.
            diff[1] = diff.get(1, 0) + int(duration / self.config.timing.heartbeat_period)
        load = p.bus_load(diff, duration, self.config.bus.bitrate)
        return {"duration_s": duration, "frames_by_length": {str(k): v for k, v in sorted(diff.items())}, **load}

    def report(self, elapsed: float | None = None, counts0: tuple[dict[int, int], float] | None = None) -> dict[str, Any]:
        sup = self.supervisor
        return {
            "timing": self.timing.report(),
            "bus": self.bus_report(counts0),
            "frames": self.stats.as_dict(),
            "implausible_tpdos": {d.name: d.implausible for d in self.devices if d.implausible},
            "safety": {
                "state": sup.state.value,
                "events": [e.as_dict() for e in sup.events],
                "invalid_actions": sup.invalid_actions,
                "clamped_setpoints": sup.clamped_setpoints,
                "emcy": [{"node": n, "code": f"0x{c:04X}", "description": d} for n, c, d in sup.emcy_received],
                "fault_cause_reads": list(self.fault_causes.records),
            },
            "policy_steps": self.policy_steps,
            "policy_answers": self.policy_answers,
            "policy_overruns": self._runner.overruns if self._runner is not None else 0,
            "perception_missing": self.perception_missing,
            "elapsed_s": elapsed,
            "can_log": str(self.can_log_path) if self.can_log_path else None,
            "can_log_frames": self._recorder.frames if self._recorder else None,
            "telemetry": str(self.telemetry_path) if self.telemetry_path else None,
        }

    @property
    def safety_state(self) -> SafetyState:
        return self.supervisor.state
