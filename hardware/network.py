"""The controller's side of the bus: canopen's Network with counting, and the SYNC/TPDO rendezvous."""

from __future__ import annotations

import threading

import can
import canopen

from .canbus import RxStats
from .errors import BusError


class ControllerNetwork(canopen.Network):
    """canopen's Network, counting what we send (for the bus load)."""

    def __init__(self, bus: can.BusABC, stats: RxStats, count_tx: bool) -> None:
        super().__init__(bus)
        self.stats = stats
        self.count_tx = count_tx
        self.tx_dlc: dict[int, int] = {}

    def check(self) -> None:
        """canopen re-raises the Notifier's last exception from every send, to surface a
        dead receive thread.  Our ReceptionGuard handles every exception and keeps the
        thread alive, so raise only if the thread really died."""
        n = self.notifier
        if n is not None and n.exception is not None:
            alive = any(getattr(t, "is_alive", lambda: True)() for t in getattr(n, "_readers", []))
            if not alive:
                raise n.exception

    send_timeout = 0.005  # s: a full transmit queue must not block the cycle

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        """canopen's send_message, with a send timeout and counting."""
        if not self.bus:
            raise BusError("not connected to a CAN bus")
        msg = can.Message(is_extended_id=can_id > 0x7FF, arbitration_id=can_id, data=data, is_remote_frame=remote)
        try:
            with self.send_lock:
                self.bus.send(msg, timeout=self.send_timeout)
        except can.CanError as exc:
            self.stats.send_errors += 1
            raise BusError(f"send 0x{can_id:03X} failed: {exc}") from exc
        self.check()
        self.stats.sent += 1
        if self.count_tx:
            n = len(data)
            self.tx_dlc[n] = self.tx_dlc.get(n, 0) + 1


class CycleSync:
    """Lets the cycle wait until every TPDO due on this SYNC has arrived."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._event = threading.Event()
        self.expected: frozenset[int] = frozenset()
        self._got: set[int] = set()
        self._since = 0.0
        self.last_rx = 0.0  # timestamp of the last TPDO of this cycle

    def begin(self, wall_time: float) -> None:
        with self._lock:
            self._got.clear()
            self._event.clear()
            self._since = wall_time
            self.last_rx = 0.0

    def arrived(self, cob_id: int, timestamp: float) -> None:
        with self._lock:
            if cob_id in self.expected and timestamp >= self._since:
                self._got.add(cob_id)
                if timestamp > self.last_rx:
                    self.last_rx = timestamp
                if len(self._got) >= len(self.expected):
                    self._event.set()

    def wait(self, timeout: float) -> bool:
        return self._event.wait(timeout)
