"""The virtual robot: six CiA 402 drives and an IMU on one python-can channel,
backed by a :class:`~flipperctl.hardware.virtual.plant.Plant`.

Usage::

    from flipperctl.hardware.virtual import VirtualRobot, NumpyPlant

    with VirtualRobot(interface="virtual", channel="vcan_test_x", plant=NumpyPlant()) as robot:
        ...  # run a controller on the same channel (same process for `virtual`)
        robot.drive("front_left").inject_fault()

The devices speak only CAN: boot-up, SDO, NMT, heartbeat, EMCY, PDOs.  python-can's
``virtual`` interface is in-process only, so the controller must run in the same
process; on ``socketcan`` (e.g. a ``vcan0``) it may run anywhere on the host.

Clock modes:

* ``"lockstep"``: the plant advances exactly one cycle (``1 / timing.cycle_hz``) per
  SYNC.  The result does not depend on how fast the controller runs: tests are
  deterministic and may run faster than real time.
* ``"realtime"``: the plant advances to wall-clock time at every SYNC (and on its
  own when SYNCs stop, so a robot whose controller died keeps moving until its
  drives react, as a real one would).

Heartbeat timeouts are wall-clock in both modes.
"""

from __future__ import annotations

import logging
import threading
import time
from types import TracebackType

import can
import canopen
import numpy as np

from ...robot import FLIPPER_NAMES, TRACK_NAMES
from .. import protocol as p
from ..config import HardwareConfig
from ..protocol import DriveUnits
from .drive import VirtualDrive
from .imu import VirtualImu
from .plant import NumpyPlant, Plant, PlantCommand

logger = logging.getLogger(__name__)

MODES = ("lockstep", "realtime")
# s: a service wake-up this much later than due is a stall of the whole process (the
# service period is 5 ms; a loaded machine wakes it 1-10 ms late).
STALL_FORGIVEN_AFTER = 0.02


class VirtualRobot:
    """Virtual drives and IMU on ``interface``/``channel``; see the module docstring."""

    def __init__(
        self,
        interface: str = "virtual",
        channel: str = "flipper0",
        plant: Plant | None = None,
        *,
        mode: str = "lockstep",
        config: HardwareConfig | None = None,
        bitrate: int | None = None,
        service_period: float = 0.005,
    ) -> None:
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        self.config = (config or HardwareConfig()).validate()
        self.interface, self.channel, self.mode = interface, channel, mode
        self.bitrate = bitrate or self.config.bus.bitrate
        self.robot = self.config.robot
        self.plant: Plant = plant if plant is not None else NumpyPlant(self.robot)
        self.period = self.config.timing.period
        self.service_period = service_period
        u = self.config.units
        flipper_units = DriveUnits(u.flipper_counts_per_rad, self.robot.flipper.max_torque)
        track_units = DriveUnits(u.track_counts_per_m, u.track_rated_torque)
        n = self.config.nodes
        self.drives: dict[str, VirtualDrive] = {}
        for i, (name, nid) in enumerate(zip(FLIPPER_NAMES, n.flippers)):
            self.drives[name] = VirtualDrive(name, nid, "flipper", i, flipper_units, self.period)
        for i, (name, nid) in enumerate(zip(TRACK_NAMES, n.tracks)):
            self.drives[name] = VirtualDrive(name, nid, "track", i, track_units, self.period)
        self.imu = VirtualImu(n.imu)
        self.nodes = [*self.drives.values(), self.imu]
        self.sync_count = 0
        self.malformed = 0
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.network: canopen.Network | None = None
        self._last_advance = 0.0
        self._last_sync = time.monotonic()

    # -- lifecycle ------------------------------------------------------------
    def start(self) -> "VirtualRobot":
        if self.network is not None:
            return self
        bus = can.Bus(interface=self.interface, channel=self.channel, bitrate=self.bitrate)
        net = canopen.Network(bus)
        net.NOTIFIER_CYCLE = 0.05  # fast shutdown
        self.network = net
        for node in self.nodes:
            node.attach(net)
        own = {node.node_id for node in self.nodes}
        for producer in range(1, 128):
            if producer not in own:
                net.subscribe(p.HEARTBEAT_BASE + producer, self._on_heartbeat)
        net.subscribe(p.NMT_COB, self._on_nmt)
        net.subscribe(p.SYNC_COB, self._on_sync)
        net.connect()
        with self._lock:
            reading = self.plant.read()
            self._sample(reading)
            self._last_advance = time.monotonic()
            for node in self.nodes:
                node.boot()
        self._stop.clear()
        self._thread = threading.Thread(target=self._service, name=f"virtual-robot {self.channel}", daemon=True)
        self._thread.start()
        logger.info("virtual robot up on %s/%s (%s)", self.interface, self.channel, self.mode)
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        for node in self.nodes:
            node.stop()
        if self.network is not None:
            net, self.network = self.network, None
            net.disconnect()
        self.plant.close()

    def __enter__(self) -> "VirtualRobot":
        return self.start()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.stop()

    # -- access ---------------------------------------------------------------
    def drive(self, name: str) -> VirtualDrive:
        try:
            return self.drives[name]
        except KeyError:
            raise KeyError(f"no drive {name!r}; drives: {', '.join(self.drives)}") from None

    @property
    def lock(self) -> threading.RLock:
        """Hold it to read or change devices and plant consistently from another thread."""
        return self._lock

    def reset_plant(self, flipper_position: np.ndarray | None = None) -> None:
        """Reset the plant (a new episode) and let every drive's brake hold the new pose."""
        with self._lock:
            self._sample(self.plant.reset(flipper_position))
            for d in self.drives.values():
                d.release_brake()

    def quiesce(self) -> None:
        """Stop every heartbeat and PDO (a robot whose nodes all went silent)."""
        with self._lock:
            for node in self.nodes:
                node.mute_heartbeat(True)
                node.pdos_muted = True

    # -- bus callbacks (notifier thread) -----------------------------------------
    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        with self._lock:
            for node in self.nodes:
                node.nmt_changed()

    def _on_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        now = time.monotonic()
        producer = can_id - p.HEARTBEAT_BASE
        with self._lock:
            for d in self.drives.values():
                d.heartbeat_seen(producer, now)

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) > 1:
            self.malformed += 1
            return
        now = time.monotonic()
        since_last, self._last_sync = now - self._last_sync, now
        with self._lock:
            # No SYNC for longer than a heartbeat period: the controller or this whole process
            # stood still, the nodes' heartbeat threads with it. Their heartbeats go out before
            # the TPDOs, so the controller, which waits for those, has them when it checks.
            for node in self.nodes:
                node.heartbeat_overdue(since_last)
            cmd = PlantCommand(
                flipper_position=np.zeros(4), flipper_velocity=np.zeros(4),
                flipper_torque_limit=np.zeros(4), track_velocity=np.zeros(2),
            )
            for d in self.drives.values():
                d.sync_timestamp = timestamp
                pos, vel, limit = d.setpoint()
                if d.kind == "flipper":
                    cmd.flipper_position[d.index] = pos
                    cmd.flipper_velocity[d.index] = vel
                    cmd.flipper_torque_limit[d.index] = limit
                else:
                    cmd.track_velocity[d.index] = vel
            self.plant.apply(cmd)
            if self.mode == "lockstep":
                self.plant.step(self.period)
                self._last_advance = time.monotonic()
            else:
                self._advance(time.monotonic())
            self._sample(self.plant.read())
            every: list[tuple[int, bytes]] = []
            sometimes: list[tuple[int, bytes]] = []
            for node in self.nodes:
                e, s = node.tpdo_frames()
                every += e
                sometimes += s
        send = self.network.send_message if self.network is not None else None
        if send is not None:
            # Every-n-th-SYNC frames first: once the every-cycle ones are in, all are.
            for cob, payload in sometimes + every:
                send(cob, payload)
        self.sync_count += 1  # counted once acted on and answered: a test can wait for it

    # -- internals ------------------------------------------------------------
    def _advance(self, now: float) -> None:
        dt = now - self._last_advance
        if dt > 0:
            self.plant.step(min(dt, 0.1))
            self._last_advance = now

    def _sample(self, r) -> None:
        for d in self.drives.values():
            if d.kind == "flipper":
                d.sample(r.flipper_position[d.index], r.flipper_velocity[d.index], r.flipper_torque[d.index])
            else:
                d.sample(r.track_position[d.index], r.track_velocity[d.index], r.track_torque[d.index])
        self.imu.sample(np.asarray(r.gyro), np.asarray(r.accel), np.asarray(r.orientation_rpy))

    def _service(self) -> None:
        woke = time.monotonic()
        while not self._stop.wait(self.service_period):
            now = time.monotonic()
            # Woken this much late, the process stood still (a garbage collection, a call
            # holding the GIL), the controller's heartbeat thread with it. A real drive's
            # consumer runs on its own processor, and the heartbeat in the kernel (socketcan
            # BCM): such a stall is no lost heartbeat, so the drives do not count it.
            stalled = now - woke - self.service_period
            woke = now
            with self._lock:
                for d in self.drives.values():
                    if stalled > STALL_FORGIVEN_AFTER:
                        d.forgive_stall(stalled, now)
                    d.check_consumer(now)
                if self.mode == "realtime" and now - self._last_advance > 2.0 * self.period:
                    self._advance(now)
                    self._sample(self.plant.read())
