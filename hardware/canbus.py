"""The controller's receive path: python-can bus, Notifier listeners, frame checks, CAN log.

python-can's Notifier calls its listeners in order in one thread; if a listener
raises, the remaining listeners miss that frame, and unless some listener handles
``on_error`` the receive thread dies.  canopen's Network also re-raises the
Notifier's stored exception from every later ``send_message``.  So here:

* every listener is wrapped in :class:`GuardedListener` (exceptions are counted and
  logged, never propagated: the next listener still gets the frame);
* :class:`ReceptionGuard` handles ``on_error`` (errors of ``bus.recv`` itself):
  counts, logs, backs off briefly, and clears the Notifier's stored exception so
  the receive thread and canopen carry on;
* :class:`FrameMonitor` sits in front of canopen: frames with an unknown id, a
  wrong length, a remote/error flag or an impossible NMT state are counted and
  dropped before canopen sees them; it also counts frames for the bus load.
* :class:`CanRecorder` writes every frame, received and own (with
  ``receive_own_messages``), with python-can's writers chosen by suffix.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import can

from . import protocol as p
from .config import BusConfig
from .errors import BusError

logger = logging.getLogger(__name__)

LOG_SUFFIXES = (".asc", ".blf", ".log", ".csv", ".trc", ".mf4")


def open_bus(config: BusConfig, receive_own_messages: bool | None = None) -> can.BusABC:
    """Open the python-can bus named by ``config`` (any interface, by configuration alone)."""
    own = config.receive_own_messages if receive_own_messages is None else receive_own_messages
    try:
        if config.interface == "remote":  # another process's bus over loopback (hardware.remote)
            from .remote import LoopbackRemoteBus

            return LoopbackRemoteBus(config.channel, receive_own_messages=own, bitrate=config.bitrate)
        return can.Bus(interface=config.interface, channel=config.channel, bitrate=config.bitrate, receive_own_messages=own)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        raise BusError(f"cannot open CAN bus {config.interface}/{config.channel}: {exc}") from exc


@dataclass
class RxStats:
    """Counters of the receive path (written by the receive thread only)."""

    received: int = 0  # frames from other nodes, accepted
    own: int = 0  # our own frames echoed back (receive_own_messages)
    sent: int = 0  # frames we sent (counted at send time)
    send_errors: int = 0
    malformed: int = 0  # wrong length / impossible content, dropped
    unknown_id: int = 0  # id nobody here expects, dropped
    error_frames: int = 0
    remote_frames: int = 0
    listener_errors: int = 0
    receive_errors: int = 0
    dlc: Counter = field(default_factory=Counter)  # data length -> frames on the bus
    malformed_ids: Counter = field(default_factory=Counter)

    def as_dict(self) -> dict[str, Any]:
        return {
            "received": self.received, "own": self.own, "sent": self.sent, "send_errors": self.send_errors, "malformed": self.malformed,
            "unknown_id": self.unknown_id, "error_frames": self.error_frames, "remote_frames": self.remote_frames,
            "listener_errors": self.listener_errors, "receive_errors": self.receive_errors,
            "malformed_ids": {f"0x{k:03X}": v for k, v in sorted(self.malformed_ids.items())},
        }


class GuardedListener(can.Listener):
    """Runs ``inner`` for every frame; an exception is counted and logged (once per
    type and then every 1000th), never passed to the Notifier."""

    def __init__(self, inner: can.Listener | Callable[[can.Message], Any], name: str, stats: RxStats) -> None:
        self.inner, self.name, self.stats = inner, name, stats
        self._seen: Counter = Counter()

    def on_message_received(self, msg: can.Message) -> None:
        try:
            self.inner(msg)
        except Exception as exc:  # noqa: BLE001 - the point of this class
            self.stats.listener_errors += 1
            key = type(exc).__name__
            self._seen[key] += 1
            if self._seen[key] == 1 or self._seen[key] % 1000 == 0:
                logger.error("CAN listener %s raised %s on 0x%X (%d so far): %s", self.name, key, msg.arbitration_id, self._seen[key], exc)

    def stop(self) -> None:
        stop = getattr(self.inner, "stop", None)
        if stop is not None:
            stop()


class ReceptionGuard(can.Listener):
    """Handles Notifier errors so reception never silently stops (see module docstring)."""

    def __init__(self, stats: RxStats) -> None:
        self.stats = stats
        self.notifier: can.Notifier | None = None
        self.last_error: BaseException | None = None
        self._consecutive = 0

    def on_message_received(self, msg: can.Message) -> None:
        self._consecutive = 0

    def on_error(self, exc: Exception) -> None:
        self.stats.receive_errors += 1
        self.last_error = exc
        n = self.stats.receive_errors
        if n == 1 or n % 100 == 0:
            logger.error("CAN receive error (%d so far), reception continues: %s", n, exc)
        if self.notifier is not None:
            self.notifier.exception = None
        self._consecutive += 1
        if self._consecutive > 3:  # errors without frames in between: back off from a failing bus
            time.sleep(0.001 if self._consecutive < 20 else 0.01)

    def stop(self) -> None:
        pass


class FrameMonitor:
    """Checks every frame against what the configured nodes may send, counts it,
    and forwards good ones to ``forward`` (canopen's MessageListener)."""

    def __init__(self, stats: RxStats, forward: Callable[[can.Message], None]) -> None:
        self.stats = stats
        self.forward = forward
        self.lengths: dict[int, frozenset[int]] = {}
        self.heartbeat_ids: set[int] = set()

    def expect(self, cob_id: int, *lengths: int) -> None:
        self.lengths[cob_id] = frozenset(lengths)

    def expect_node(self, node_id: int) -> None:
        """Frames any CANopen node may send: EMCY, SDO response, heartbeat."""
        self.expect(p.EMCY_BASE + node_id, 8)
        self.expect(p.SDO_TX_BASE + node_id, 8)
        self.expect(p.HEARTBEAT_BASE + node_id, 1)
        self.heartbeat_ids.add(p.HEARTBEAT_BASE + node_id)

    def __call__(self, msg: can.Message) -> None:
        s = self.stats
        if msg.is_error_frame:
            s.error_frames += 1
            return
        s.dlc[len(msg.data)] += 1
        if not msg.is_rx:
            s.own += 1
            return
        if msg.is_remote_frame:
            s.remote_frames += 1
            return
        cob = msg.arbitration_id
        allowed = self.lengths.get(cob) if not msg.is_extended_id else None
        if allowed is None:
            s.unknown_id += 1
            return
        if len(msg.data) not in allowed or (cob in self.heartbeat_ids and (msg.data[0] & 0x7F) not in p.NMT_STATES):
            s.malformed += 1
            s.malformed_ids[cob] += 1
            return
        s.received += 1
        self.forward(msg)


class CanRecorder(can.Listener):
    """Writes every frame to ``path`` with python-can's writer for its suffix
    (.asc, .blf, .log for candump, .csv, .trc, .mf4); thread-safe."""

    def __init__(self, path: str | Path) -> None:
        path = Path(path)
        if path.suffix.lower() not in LOG_SUFFIXES:
            raise BusError(f"CAN log {path}: suffix must be one of {', '.join(LOG_SUFFIXES)}")
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self.writer = can.Logger(str(path))
        self.frames = 0
        self._last_channel: object = None
        self._channel_ok = True
        self._lock = threading.Lock()
        self._closed = False

    def on_message_received(self, msg: can.Message) -> None:
        with self._lock:
            if not self._closed:
                if msg.channel is not None and msg.channel != self._last_channel:
                    self._last_channel = msg.channel
                    number = can.util.channel2int(msg.channel)
                    # BLF/ASC store a channel number; a name like "vcan_test_1712..." would overflow it.
                    self._channel_ok = number is None or 0 <= number < 255
                if not self._channel_ok:
                    msg.channel = None  # this message object is ours (each receiver gets its own)
                self.writer(msg)
                self.frames += 1

    def stop(self) -> None:
        with self._lock:
            if not self._closed:
                self._closed = True
                self.writer.stop()
