"""Fault injection between the controller and the devices.

FaultRelay joins two python-can channels (the controller's and the devices')
and forwards every frame, applying the faults of a FaultSpec on the way:
dropped, delayed, duplicated, reordered and corrupted frames, wrong payload
lengths, the frames of given COB-IDs (a drive's EMCY), a silenced node, a frozen node (its frames keep coming with the
payloads it sent when the freeze began), and error frames.  It speaks only
CAN, so neither side can tell it from a bad cable or a failing device.
Policy faults wrap the policy instead: SlowPolicy makes every call take longer
(cycle overruns), NaNPolicy starts returning NaN.

Faults act in the window [start, stop) seconds after the relay starts (stop
None: until the relay stops), so that recovery after a fault clears can be
tested.
"""

from __future__ import annotations

import heapq
import itertools
import threading
import time
from dataclasses import dataclass, field

import can
import numpy as np

from ...policies.runtime.interface import PolicyWrapper
from .. import protocol as p

DIRECTIONS = ("to_controller", "to_devices", "both")


@dataclass
class FaultSpec:
    drop: float = 0.0  # probability per frame
    delay: float = 0.0  # s added to every frame (the fault matrix goes up to 0.05)
    duplicate: float = 0.0  # probability a frame is sent twice
    reorder: float = 0.0  # probability a frame is held back and sent after the next one
    corrupt: float = 0.0  # probability one payload byte is flipped
    wrong_length: float = 0.0  # probability the payload loses or gains a byte
    silence_node: int | None = None  # every frame from this node id is dropped
    freeze_node: int | None = None  # this node's frames repeat the payloads from the start of the fault
    error_frames: float = 0.0  # probability per frame of an extra error frame
    drop_ids: tuple[int, ...] = ()  # every frame with one of these COB-IDs is dropped (a drive's EMCY, say)
    direction: str = "to_controller"
    start: float = 0.0
    stop: float | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("drop", "duplicate", "reorder", "corrupt", "wrong_length", "error_frames"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"FaultSpec.{name} is a probability in [0, 1], got {v}")
        if any(not 0 <= c <= 0x7FF for c in self.drop_ids):
            raise ValueError(f"FaultSpec.drop_ids are 11-bit COB-IDs, got {[hex(c) for c in self.drop_ids]}")
        if not 0.0 <= self.delay <= 1.0:
            raise ValueError(f"FaultSpec.delay must be in [0, 1] s, got {self.delay}")
        if self.direction not in DIRECTIONS:
            raise ValueError(f"FaultSpec.direction must be one of {DIRECTIONS}, got {self.direction!r}")


def node_of(cob_id: int) -> int | None:
    """The node id a frame comes from (None for SYNC, NMT and time stamps)."""
    function = cob_id & 0x780
    if cob_id in (p.SYNC_COB, p.NMT_COB) or function == 0x100:
        return None
    return cob_id & 0x7F


@dataclass
class FaultCounts:
    forwarded: int = 0
    dropped: int = 0
    delayed: int = 0
    duplicated: int = 0
    reordered: int = 0
    corrupted: int = 0
    wrong_length: int = 0
    silenced: int = 0
    dropped_by_id: int = 0  # frames of FaultSpec.drop_ids
    frozen: int = 0
    error_frames: int = 0
    per_direction: dict = field(default_factory=lambda: {"to_controller": 0, "to_devices": 0})
    # The most heartbeats of one producer dropped in a row: 2 is a lost node
    # (timing.heartbeat_timeout tolerates one), a stop is then the right reaction.
    heartbeats_dropped_in_a_row: int = 0


class FaultRelay:
    """Forwards frames between ``controller_channel`` and ``device_channel`` with faults."""

    def __init__(self, controller_channel: str, device_channel: str, spec: FaultSpec | None = None, interface: str = "virtual") -> None:
        self.spec = spec or FaultSpec()
        self.interface = interface
        self.channels = (controller_channel, device_channel)
        self.counts = FaultCounts()
        self._rng = np.random.default_rng(self.spec.seed)
        self._rng_lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._buses: list[can.BusABC] = []
        self._frozen: dict[int, bytes] = {}
        self._t0 = 0.0
        self._seq = itertools.count()
        self._heartbeat_run: dict[int, int] = {}  # producer -> heartbeats dropped since its last forwarded one

    # -- lifecycle ------------------------------------------------------------
    def start(self) -> "FaultRelay":
        ctl = can.Bus(interface=self.interface, channel=self.channels[0], receive_own_messages=False)
        dev = can.Bus(interface=self.interface, channel=self.channels[1], receive_own_messages=False)
        self._buses = [ctl, dev]
        self._t0 = time.monotonic()
        self._stop.clear()
        for src, dst, name in ((dev, ctl, "to_controller"), (ctl, dev, "to_devices")):
            t = threading.Thread(target=self._pump, args=(src, dst, name), name=f"fault-relay {name}", daemon=True)
            t.start()
            self._threads.append(t)
        return self

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads.clear()
        for b in self._buses:
            b.shutdown()
        self._buses.clear()

    def __enter__(self) -> "FaultRelay":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def active(self) -> bool:
        t = time.monotonic() - self._t0
        s = self.spec
        return t >= s.start and (s.stop is None or t < s.stop)

    # -- forwarding -------------------------------------------------------------
    def _u(self) -> float:
        with self._rng_lock:
            return float(self._rng.random())

    def _pump(self, src: can.BusABC, dst: can.BusABC, direction: str) -> None:
        pending: list[tuple[float, int, can.Message]] = []  # (due, seq, msg): delayed frames
        held: can.Message | None = None  # a frame held back for reordering
        s = self.spec
        applies = s.direction in (direction, "both")
        while not self._stop.is_set():
            msg = src.recv(timeout=0.0005 if pending else 0.005)
            now = time.monotonic()
            if msg is not None:
                out = self._apply(msg, direction) if applies and self.active() else [msg]
                for m in out:
                    if applies and self.active() and s.reorder > 0 and held is None and self._u() < s.reorder:
                        held = m
                        self.counts.reordered += 1
                        continue
                    due = now + (s.delay if applies and self.active() else 0.0)
                    heapq.heappush(pending, (due, next(self._seq), m))
                    if held is not None:
                        heapq.heappush(pending, (due, next(self._seq), held))
                        held = None
            while pending and pending[0][0] <= time.monotonic():
                _, _, m = heapq.heappop(pending)
                try:
                    dst.send(m, timeout=0.01)
                    self.counts.forwarded += 1
                    self.counts.per_direction[direction] += 1
                except can.CanError:
                    pass

    def _apply(self, msg: can.Message, direction: str) -> list[can.Message]:
        s = self.spec
        c = self.counts
        node = node_of(msg.arbitration_id)
        if s.silence_node is not None and node == s.silence_node:
            c.silenced += 1
            return []
        if msg.arbitration_id in s.drop_ids and not msg.is_error_frame:
            c.dropped_by_id += 1
            return []
        if s.freeze_node is not None and node == s.freeze_node and not msg.is_error_frame:
            key = msg.arbitration_id
            if key not in self._frozen:
                self._frozen[key] = bytes(msg.data)
            elif bytes(msg.data) != self._frozen[key]:
                c.frozen += 1
            msg = _copy(msg, self._frozen[key])
        dropped = s.drop > 0 and self._u() < s.drop
        if msg.arbitration_id & 0x780 == p.HEARTBEAT_BASE:
            run = self._heartbeat_run[msg.arbitration_id] = self._heartbeat_run.get(msg.arbitration_id, 0) + 1 if dropped else 0
            c.heartbeats_dropped_in_a_row = max(c.heartbeats_dropped_in_a_row, run)
        if dropped:
            c.dropped += 1
            return []
        if s.delay > 0:
            c.delayed += 1
        data = bytearray(msg.data)
        if s.corrupt > 0 and data and self._u() < s.corrupt:
            with self._rng_lock:
                i = int(self._rng.integers(len(data)))
                data[i] ^= int(self._rng.integers(1, 256))
            c.corrupted += 1
        if s.wrong_length > 0 and self._u() < s.wrong_length:
            data = data[:-1] if len(data) > 0 and self._u() < 0.5 else (data + b"\x00" if len(data) < 8 else data[:-1])
            c.wrong_length += 1
        out = [_copy(msg, bytes(data))]
        if s.duplicate > 0 and self._u() < s.duplicate:
            out.append(_copy(msg, bytes(data)))
            c.duplicated += 1
        if s.error_frames > 0 and self._u() < s.error_frames:
            out.append(can.Message(is_error_frame=True, arbitration_id=0, data=b"", is_extended_id=False))
            c.error_frames += 1
        return out


def _copy(msg: can.Message, data: bytes) -> can.Message:
    return can.Message(
        arbitration_id=msg.arbitration_id,
        data=data,
        dlc=len(data),
        is_extended_id=msg.is_extended_id,
        is_remote_frame=msg.is_remote_frame,
        is_error_frame=msg.is_error_frame,
        timestamp=msg.timestamp,
    )


class SlowPolicy(PolicyWrapper):
    """A policy that busy-waits ``seconds`` longer on every call (a slow policy must not hold up the cycle)."""

    def __init__(self, policy, seconds: float) -> None:
        super().__init__(policy)
        self.seconds = seconds

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        end = time.perf_counter() + self.seconds
        while time.perf_counter() < end:
            pass
        return self.policy(obs)


class NaNPolicy(PolicyWrapper):
    """A policy that returns NaN from call number ``after`` on."""

    def __init__(self, policy, after: int = 0) -> None:
        super().__init__(policy)
        self.after = after
        self.calls = 0

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        self.calls += 1
        a = np.asarray(self.policy(obs), dtype=np.float32)
        return np.full_like(a, np.nan) if self.calls > self.after else a
