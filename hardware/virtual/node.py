"""A virtual CANopen slave: canopen's LocalNode (SDO server, NMT slave, heartbeat
producer, EMCY producer) plus what LocalNode lacks: PDOs that honour the mapping
the master configured over SDO, received RPDOs latched until SYNC, TPDOs sent on
SYNC (every n-th SYNC for transmission type n).
"""

from __future__ import annotations

import logging
import struct
from dataclasses import dataclass
from typing import Callable

import canopen
from canopen.objectdictionary import datatypes
from canopen.sdo import SdoAbortedError

from .. import protocol as p

logger = logging.getLogger(__name__)

_STRUCT = {datatypes.UNSIGNED8: "B", datatypes.INTEGER8: "b", datatypes.UNSIGNED16: "H", datatypes.INTEGER16: "h",
           datatypes.UNSIGNED32: "I", datatypes.INTEGER32: "i", datatypes.BOOLEAN: "?"}

ABORT_CANNOT_MAP = 0x06040041
ABORT_VALUE_RANGE = 0x06090030
EMCY_PDO_LENGTH = 0x8210  # PDO not processed due to length error


@dataclass
class _Pdo:
    cob_id: int
    transmission_type: int
    keys: tuple[tuple[int, int], ...]
    packer: struct.Struct
    counter: int = 0


class VirtualNode:
    """Base of the virtual drives and the virtual IMU.  Subclasses provide
    ``value(index, subindex) -> int`` for TPDO content and ``store(index,
    subindex, value)`` for RPDO content."""

    def __init__(self, name: str, node_id: int, eds: str) -> None:
        self.name = name
        self.node_id = node_id
        self.node = canopen.LocalNode(node_id, canopen.import_od(str(p.data_file(eds)), node_id))
        self.node.add_write_callback(self._on_sdo_write)
        self.node.add_read_callback(self._on_sdo_read)
        self._rpdos: list[_Pdo] = []
        self._tpdos: list[_Pdo] = []
        self._latched: dict[int, bytes] = {}
        self._rpdo_arrivals: dict[int, int] = {}  # synchronous RPDO frames per COB-ID since the last SYNC
        self.frames_per_sync = 0  # at the last SYNC: the most frames one RPDO had sent since the one before
        self._operational = False
        self.heartbeat_muted = False
        self.pdos_muted = False
        self.rx_length_errors = 0
        self.send: Callable[[int, bytes], None] = lambda cob, data: None

    # -- hooks for subclasses ----------------------------------------------
    def value(self, index: int, subindex: int) -> int:
        raise SdoAbortedError(ABORT_CANNOT_MAP)

    def store(self, index: int, subindex: int, value: int) -> None:
        raise SdoAbortedError(ABORT_CANNOT_MAP)

    def live(self, index: int, subindex: int) -> int | None:
        """Value for an SDO read of process data (None: use the stored value)."""
        return None

    def on_write(self, index: int, subindex: int, value: int) -> None:
        """An SDO write arrived (already validated for mapping objects)."""

    def on_nmt(self, state: str) -> None:
        """NMT state changed (after PDO tables were rebuilt)."""

    # -- network --------------------------------------------------------------
    def attach(self, network: canopen.Network) -> None:
        network.add_node(self.node)
        self.send = network.send_message

    def boot(self) -> None:
        """Power-on / reset: boot-up message, then PRE-OPERATIONAL (heartbeat per 0x1017)."""
        self._operational = False
        self.node.nmt._state = 0
        self.send(p.HEARTBEAT_BASE + self.node_id, bytes([p.NMT_BOOTUP]))
        self.node.nmt.send_command(canopen.nmt.NMT_COMMANDS["PRE-OPERATIONAL"])
        if self.heartbeat_muted:
            self.node.nmt.stop_heartbeat()

    def nmt_changed(self) -> None:
        """Called after every NMT command on the bus."""
        state = self.node.nmt.state
        if state == "INITIALISING":  # reset node / reset communication
            self.reset_application()
            self.boot()
            state = self.node.nmt.state
        operational = state == "OPERATIONAL"
        if operational and not self._operational:
            self._build_pdos()
        self._operational = operational
        self.on_nmt(state)

    def reset_application(self) -> None:
        """NMT reset: the object dictionary goes back to its defaults."""
        self.node.data_store.clear()

    def mute_heartbeat(self, muted: bool = True) -> None:
        """Stop (or restart) producing heartbeats: a node whose heartbeat is lost."""
        self.heartbeat_muted = muted
        if muted:
            self.node.nmt.stop_heartbeat()
        else:
            self.node.nmt.start_heartbeat(int(self.node.sdo[p.PRODUCER_HEARTBEAT].raw))

    def heartbeat_overdue(self, silent_for: float) -> None:
        """One heartbeat out of turn if this node produces them and ``silent_for`` s exceed its
        period: what a real node, on a processor of its own, sent while this process stood still."""
        nmt = self.node.nmt
        if nmt._send_task is not None and not self.heartbeat_muted and silent_for * 1000.0 > nmt._heartbeat_time_ms:
            self.send(p.HEARTBEAT_BASE + self.node_id, bytes([nmt._state]))

    def stop(self) -> None:
        self.node.nmt.stop_heartbeat()

    @property
    def operational(self) -> bool:
        return self._operational

    # -- PDOs -----------------------------------------------------------------
    def _od_var(self, index: int, subindex: int):
        obj = self.node.object_dictionary[index]
        return obj if isinstance(obj, canopen.objectdictionary.ODVariable) else obj[subindex]

    def _read_pdo(self, comm: int, mapping: int) -> _Pdo | None:
        sdo = self.node.sdo
        cob = int(sdo[comm][1].raw)
        if cob & 0x80000000:
            return None
        count = int(sdo[mapping][0].raw)
        keys, fmt = [], "<"
        for k in range(1, count + 1):
            v = int(sdo[mapping][k].raw)
            index, sub = v >> 16, (v >> 8) & 0xFF
            keys.append((index, sub))
            fmt += _STRUCT[self._od_var(index, sub).data_type]
        return _Pdo(cob & 0x7FF, int(sdo[comm][2].raw), tuple(keys), struct.Struct(fmt))

    def _build_pdos(self) -> None:
        network = self.node.network
        for pdo in self._rpdos:
            network.unsubscribe(pdo.cob_id, self._on_rpdo)
        self._rpdos, self._tpdos = [], []
        for i in range(4):
            if p.RPDO_COMM + i in self.node.object_dictionary:
                pdo = self._read_pdo(p.RPDO_COMM + i, p.RPDO_MAP + i)
                if pdo is not None:
                    self._rpdos.append(pdo)
                    network.subscribe(pdo.cob_id, self._on_rpdo)
            if p.TPDO_COMM + i in self.node.object_dictionary:
                pdo = self._read_pdo(p.TPDO_COMM + i, p.TPDO_MAP + i)
                if pdo is not None:
                    self._tpdos.append(pdo)
        self._latched.clear()

    def _on_rpdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if not self._operational:
            return
        for pdo in self._rpdos:
            if pdo.cob_id == can_id:
                if len(data) != pdo.packer.size:
                    self.rx_length_errors += 1
                    self.emcy(EMCY_PDO_LENGTH, 0x10, bytes([len(data)]))
                    return
                if 1 <= pdo.transmission_type <= 240:
                    self._latched[can_id] = bytes(data)  # synchronous: acts on the next SYNC
                    self._rpdo_arrivals[can_id] = self._rpdo_arrivals.get(can_id, 0) + 1
                else:
                    self._apply_rpdo(pdo, bytes(data))
                return

    def _apply_rpdo(self, pdo: _Pdo, data: bytes) -> None:
        for key, value in zip(pdo.keys, pdo.packer.unpack(data)):
            self.store(key[0], key[1], int(value))

    def apply_latched(self) -> None:
        """SYNC: synchronous RPDOs received since the last SYNC take effect (the newest
        of each; two or more of one RPDO mean a SYNC between them was lost)."""
        self.frames_per_sync = max(self._rpdo_arrivals.values(), default=0)
        self._rpdo_arrivals.clear()
        if not self._latched:
            return
        for pdo in self._rpdos:
            data = self._latched.pop(pdo.cob_id, None)
            if data is not None:
                self._apply_rpdo(pdo, data)

    def tpdo_frames(self) -> tuple[list[tuple[int, bytes]], list[tuple[int, bytes]]]:
        """SYNC: the TPDOs due now, split into (every-cycle, every-n-th) frames."""
        every, sometimes = [], []
        if not self._operational or self.pdos_muted:
            return every, sometimes
        for pdo in self._tpdos:
            t = pdo.transmission_type
            if not 1 <= t <= 240:
                continue
            pdo.counter += 1
            if pdo.counter >= t:
                pdo.counter = 0
                frame = (pdo.cob_id, pdo.packer.pack(*(self.value(i, s) for i, s in pdo.keys)))
                (every if t == 1 else sometimes).append(frame)
        return every, sometimes

    def emcy(self, code: int, register: int, data: bytes = b"") -> None:
        self.send(p.EMCY_BASE + self.node_id, struct.pack("<HB5s", code, register, data))

    # -- SDO callbacks ------------------------------------------------------
    def _on_sdo_read(self, index: int, subindex: int, od) -> int | None:
        return self.live(index, subindex)

    def _on_sdo_write(self, index: int, subindex: int, od, data: bytes) -> None:
        if (p.RPDO_MAP <= index < p.RPDO_MAP + 4 or p.TPDO_MAP <= index < p.TPDO_MAP + 4) and subindex >= 1:
            v = int.from_bytes(data, "little")
            if v:
                mi, ms, bits = v >> 16, (v >> 8) & 0xFF, v & 0xFF
                try:
                    var = self._od_var(mi, ms)
                except KeyError:
                    raise SdoAbortedError(ABORT_CANNOT_MAP) from None
                if not var.pdo_mappable or var.data_type not in _STRUCT or len(var) != bits:
                    raise SdoAbortedError(ABORT_CANNOT_MAP)
        if od.data_type in _STRUCT:
            value = struct.unpack("<" + _STRUCT[od.data_type], bytes(data))[0]
            self.on_write(index, subindex, int(value))
