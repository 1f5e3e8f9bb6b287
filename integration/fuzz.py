"""Frame fuzzing: random and mutated CAN frames injected into the running controller.

A controller armed against the virtual robot (python-can ``virtual`` bus, lockstep)
gets bursts of frames from a third bus on its channel, drawn by hypothesis: unknown
ids (standard and extended), wrong lengths on every id a node may send, PDOs whose
values are out of range, EMCYs and heartbeats with odd payloads, remote frames,
error frames, long bursts, and frames of the bus's own traffic mutated (length, id,
remote flag). Each frame carries the reaction the frame checks and the fault matrix
call for, taken from the protocol table (what each configured node may send), not
from the controller's code:

=====================  ==============================================================
frame                  expected
=====================  ==============================================================
error frame            counted (``error_frames``), ignored
remote frame           counted (``remote_frames``), ignored
unknown id             counted (``unknown_id``), ignored (extended ids too)
wrong length           counted (``malformed``), ignored (heartbeat with an impossible
                       NMT state too)
implausible TPDO       counted (the device's ``implausible``), its values not used
SDO answer unasked     accepted, ignored
heartbeat OPERATIONAL  accepted, no reaction (toggle bit set or not)
EMCY, error class 0    accepted, no reaction (an error reset)
EMCY, error            safe stop: FAULT, the message names the node and the code
heartbeat, not         safe stop: QUICK_STOP, the message names the node's NMT state
OPERATIONAL
=====================  ==============================================================

After every burst: the counters moved by exactly what the burst's frames call for, no
listener and no receive error, the receive thread alive, no exception from the
cycle, and the supervisor armed, or stopped as the burst's frames call for (then the
operator resets the faults and re-arms, and the fuzzing goes on). Frames the virtual
devices act on (NMT, SYNC, their RPDOs and SDO requests, the controller's heartbeat)
are never injected: they address the devices, and the devices' answer is no reaction
of the controller's.

    flipper bench fuzz --frames 10000   # records benchmarks/fuzz.json
"""

from __future__ import annotations

import argparse
import shlex
import struct
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import can

from ..hardware import protocol as p
from ..hardware.config import HardwareConfig
from ..hardware.controller import FlipperController
from ..hardware.errors import ArmingError, BringUpError
from ..hardware.safety import SafetyState
from ..hardware.virtual import NumpyPlant, VirtualRobot
from ..policies.runtime.simple import HoldPolicy
from .benchmark_report import ROOT, measure

# What the controller must do with a frame (see the module docstring).
COUNTERS = ("error_frames", "remote_frames", "unknown_id", "malformed", "implausible")
IGNORED = "ignored"  # accepted and of no consequence
EMCY_STOP = "emcy_stop"
NMT_STOP = "nmt_stop"
REACTIONS = (*COUNTERS, IGNORED, EMCY_STOP, NMT_STOP)


@dataclass(frozen=True)
class Frame:
    """One frame to inject, what kind it is and what it calls for."""

    kind: str
    expect: str  # one of REACTIONS
    arbitration_id: int
    data: bytes = b""
    extended: bool = False
    remote: bool = False
    error: bool = False
    node: str | None = None  # the configured node it claims to come from

    def message(self) -> can.Message:
        if self.remote:  # a remote frame requests ``len(data)`` bytes and carries none
            return can.Message(arbitration_id=self.arbitration_id, dlc=len(self.data), is_extended_id=self.extended, is_remote_frame=True)
        return can.Message(arbitration_id=self.arbitration_id, data=self.data, dlc=len(self.data), is_extended_id=self.extended,
                           is_error_frame=self.error)


@dataclass
class BusTable:
    """What each configured node may send, and the ids the virtual devices act on."""

    nodes: dict[int, str]  # node id -> name
    lengths: dict[int, int]  # COB-ID -> the one payload length allowed
    tpdos: dict[int, tuple[str, str, int]]  # COB-ID -> (node, "drive1" / "drive2" / "imu<k>", node id)
    device_ids: frozenset[int]  # COB-IDs the virtual devices act on: never injected
    counts_per_unit: dict[str, float]
    velocity_limit_counts: dict[str, float]  # |velocity| beyond which a TPDO2 is implausible, in counts
    samples: list[tuple[int, bytes]] = field(default_factory=list)  # frames of the bus's own traffic, to mutate

    @classmethod
    def build(cls, config: HardwareConfig, device_ids: set[int]) -> "BusTable":
        n, t, r, s, u = config.nodes, config.timing, config.robot, config.safety, config.units
        nodes = {nid: name for name, nid in n.drives.items()} | {n.imu: "imu"}
        lengths: dict[int, int] = {}
        tpdos: dict[int, tuple[str, str, int]] = {}
        for nid, name in nodes.items():
            lengths[p.EMCY_BASE + nid] = 8
            lengths[p.SDO_TX_BASE + nid] = 8
            lengths[p.HEARTBEAT_BASE + nid] = 1
        for name, nid in n.drives.items():
            for layout, kind in ((p.DRIVE_TPDO1, "drive1"), (p.drive_tpdo2(t.velocity_tpdo_every), "drive2")):
                cob = p.tpdo_cob_id(layout.number, nid)
                lengths[cob] = layout.size
                tpdos[cob] = (name, kind, nid)
        for k, layout in enumerate(p.IMU_TPDOS):
            cob = p.tpdo_cob_id(layout.number, n.imu)
            lengths[cob] = layout.size
            tpdos[cob] = ("imu", f"imu{k}", n.imu)
        flippers = set(list(n.drives)[: len(n.flippers)])
        counts = {name: u.flipper_counts_per_rad if name in flippers else u.track_counts_per_m for name in n.drives}
        vmax = {name: (r.flipper.max_velocity if name in flippers else r.track.max_speed) for name in n.drives}
        vlimit = {name: s.velocity_margin * vmax[name] * counts[name] for name in n.drives}
        # Heartbeats of producers other than the controller reach the drives' consumers, which
        # watch the controller's alone: those ids are fair game.
        acted_on = {c for c in device_ids if not (p.HEARTBEAT_BASE < c <= p.HEARTBEAT_BASE + 0x7F and c != p.HEARTBEAT_BASE + n.controller)}
        return cls(nodes, lengths, tpdos, frozenset(acted_on), counts, vlimit)


def frame_strategy(table: BusTable, config: HardwareConfig):
    """A hypothesis strategy of one Frame (hypothesis is imported here: only fuzzing needs it)."""
    from hypothesis import strategies as st

    n = config.nodes
    node_ids = sorted(table.nodes)
    expected = set(table.lengths)
    forbidden = expected | table.device_ids
    unknown_std = st.integers(0, 0x7FF).filter(lambda c: c not in forbidden)
    payload = st.binary(min_size=0, max_size=8)

    def unknown(cob: int, data: bytes) -> Frame:
        return Frame("unknown id", "unknown_id", cob, data)

    def extended(cob: int, data: bytes) -> Frame:
        return Frame("unknown extended id", "unknown_id", cob, data, extended=True)

    def wrong_length(cob: int, data: bytes) -> Frame:
        return Frame("wrong length", "malformed", cob, data, node=table.nodes.get(cob & 0x7F))

    @st.composite
    def wrong_length_frame(draw) -> Frame:
        cob = draw(st.sampled_from(sorted(expected)))
        data = draw(st.binary(min_size=0, max_size=8).filter(lambda d: len(d) != table.lengths[cob]))
        return wrong_length(cob, data)

    @st.composite
    def heartbeat(draw) -> Frame:
        nid = draw(st.sampled_from(node_ids))
        cob, name = p.HEARTBEAT_BASE + nid, table.nodes[nid]
        toggle = draw(st.sampled_from((0, 0x80)))
        bad = draw(st.integers(0, 0x7F).filter(lambda v: v not in p.NMT_STATES))
        return draw(st.sampled_from((
            Frame("heartbeat, impossible NMT state", "malformed", cob, bytes([bad | toggle]), node=name),
            Frame("heartbeat OPERATIONAL", IGNORED, cob, bytes([p.NMT_OPERATIONAL | toggle]), node=name),
        )))

    @st.composite
    def heartbeat_not_operational(draw) -> Frame:
        nid = draw(st.sampled_from(node_ids))
        state = draw(st.sampled_from((p.NMT_BOOTUP, p.NMT_STOPPED, p.NMT_PRE_OPERATIONAL)))
        toggle = draw(st.sampled_from((0, 0x80)))
        return Frame("heartbeat, not OPERATIONAL", NMT_STOP, p.HEARTBEAT_BASE + nid, bytes([state | toggle]), node=table.nodes[nid])

    @st.composite
    def emcy(draw) -> Frame:
        nid = draw(st.sampled_from(node_ids))
        code = draw(st.integers(0, 0xFFFF))
        rest = draw(st.binary(min_size=6, max_size=6))
        data = struct.pack("<H", code) + rest
        if code & 0xFF00:
            return Frame("EMCY, error", EMCY_STOP, p.EMCY_BASE + nid, data, node=table.nodes[nid])
        return Frame("EMCY, error reset class", IGNORED, p.EMCY_BASE + nid, data, node=table.nodes[nid])

    @st.composite
    def sdo_answer(draw) -> Frame:
        nid = draw(st.sampled_from(node_ids))
        return Frame("SDO answer nobody asked for", IGNORED, p.SDO_TX_BASE + nid, draw(st.binary(min_size=8, max_size=8)), node=table.nodes[nid])

    @st.composite
    def implausible_tpdo(draw) -> Frame:
        cob = draw(st.sampled_from(sorted(table.tpdos)))
        name, kind, nid = table.tpdos[cob]
        if kind == "drive1":
            # A valid statusword (OPERATION ENABLED), a torque beyond torque_margin x rated (1000 per mille).
            permille = draw(st.integers(int(1000 * config.safety.torque_margin) + 1, 32767)) * draw(st.sampled_from((1, -1)))
            position = draw(st.integers(-(2**31), 2**31 - 1))
            data = struct.pack("<Hih", 0x1237, position, permille)
        elif kind == "drive2":
            limit = int(table.velocity_limit_counts[name] * 100)
            v = draw(st.integers(limit, 2**31 - 1)) * draw(st.sampled_from((1, -1)))
            data = struct.pack("<iH", max(-(2**31), v), draw(st.integers(0, 0xFFFF)))
        else:
            k = int(kind[3:])
            lsb = (p.GYRO_LSB, p.ACCEL_LSB, p.ANGLE_LSB)[k]
            limit = (config.safety.gyro_range, config.safety.accel_range, 3.1416 + 1e-3)[k]
            low = int(limit / lsb) + 2
            if low > 32767:  # full scale is within range (the accelerometer): a length error instead
                return wrong_length(cob, draw(st.binary(min_size=0, max_size=5)))
            values = draw(st.lists(st.integers(-32768, 32767), min_size=3, max_size=3))
            i = draw(st.integers(0, 2))
            values[i] = draw(st.integers(low, 32767)) * draw(st.sampled_from((1, -1)))
            data = struct.pack("<hhh", *values)
        return Frame("implausible TPDO values", "implausible", cob, data, node=name)

    @st.composite
    def remote(draw) -> Frame:
        cob = draw(st.integers(0, 0x7FF))
        return Frame("remote frame", "remote_frames", cob, bytes(draw(st.integers(0, 8))), remote=True)

    error = st.builds(lambda cob: Frame("error frame", "error_frames", cob, b"", error=True), st.integers(0, 0x7FF))

    @st.composite
    def mutated(draw) -> Frame:
        """A frame of the bus's own traffic with its length, id or remote flag changed."""
        cob, data = draw(st.sampled_from(table.samples)) if table.samples else (p.HEARTBEAT_BASE + node_ids[0], b"\x05")
        how = draw(st.sampled_from(("length", "id", "remote")))
        if how == "remote":
            return Frame("mutated: remote flag set", "remote_frames", cob, bytes(len(data)), remote=True)
        if how == "id" or cob not in expected:
            new = draw(unknown_std)
            return Frame("mutated: id changed", "unknown_id", new, data)
        want = table.lengths[cob]
        cut = draw(st.integers(0, 8).filter(lambda k: k != want))
        return Frame("mutated: length changed", "malformed", cob, (data + bytes(8))[:cut], node=table.nodes.get(cob & 0x7F))

    garbage = st.one_of(
        st.builds(unknown, unknown_std, payload),
        st.builds(extended, st.integers(0x800, 0x1FFFFFFF), payload),
        wrong_length_frame(), heartbeat(), implausible_tpdo(), remote(), error, mutated(), sdo_answer(),
    )
    return garbage, emcy(), heartbeat_not_operational()


def burst_strategy(table: BusTable, config: HardwareConfig, max_burst: int = 12):
    """A burst: mostly a handful of garbage frames, sometimes a long run of one, sometimes
    an EMCY among garbage, sometimes a lone non-OPERATIONAL heartbeat."""
    from hypothesis import strategies as st

    garbage, emcy, not_operational = frame_strategy(table, config)
    return st.one_of(
        st.lists(garbage, min_size=1, max_size=max_burst),
        st.builds(lambda f, k: [f] * k, garbage, st.integers(16, 64)),
        st.builds(lambda a, e, b: [*a, e, *b], st.lists(garbage, max_size=3), emcy, st.lists(garbage, max_size=3)),
        st.builds(lambda f: [f], not_operational),
    )


class FuzzFailure(AssertionError):
    """A burst got a reaction other than the one its frames call for."""


class FuzzHarness:
    """The armed controller, the virtual robot and the injecting bus; ``inject`` runs one burst
    and checks the properties of the module docstring."""

    def __init__(self, channel: str, config: HardwareConfig | None = None, wait: float = 2.0) -> None:
        self.config = (config or HardwareConfig()).with_bus(interface="virtual", channel=channel).validate()
        self.wait = wait
        self.frames = Counter()  # kind -> frames injected
        self.expected = Counter()  # reaction -> frames
        self.stops = Counter()  # EMCY_STOP / NMT_STOP -> bursts that stopped the robot
        self.bursts = 0
        self.rearm_tries = 0
        self._stack: list[Any] = []

    # -- set-up ---------------------------------------------------------------------
    def __enter__(self) -> "FuzzHarness":
        cfg = self.config
        self.robot = VirtualRobot("virtual", cfg.bus.channel, NumpyPlant(), mode="lockstep", config=cfg).start()
        self._stack.append(self.robot.stop)
        self.ctl = FlipperController(cfg, HoldPolicy(), realtime=False)
        self._stack.append(self.ctl.cleanup)
        self.tap = can.Bus(interface="virtual", channel=cfg.bus.channel)
        self._stack.append(self.tap.shutdown)
        self.ctl.configure()
        self.ctl.activate()
        for _ in range(20):
            self.ctl.step()
        self.table = BusTable.build(cfg, set(self.robot.network.subscribers))
        seen: dict[int, bytes] = {}
        while (msg := self.tap.recv(0.0)) is not None:  # the bus's own traffic so far, one frame per id
            if not msg.is_error_frame and not msg.is_remote_frame and not msg.is_extended_id and msg.arbitration_id not in self.table.device_ids:
                seen.setdefault(msg.arbitration_id, bytes(msg.data))
        self.table.samples = sorted(seen.items())
        self.tap.shutdown()
        self.inject_bus = can.Bus(interface="virtual", channel=cfg.bus.channel)
        self._stack.append(self.inject_bus.shutdown)
        self._check_armed("after bring-up")
        return self

    def __exit__(self, *exc: object) -> None:
        while self._stack:
            try:
                self._stack.pop()()
            except Exception:  # noqa: BLE001 - tear down the rest
                pass

    # -- counters -----------------------------------------------------------------------
    def counters(self) -> dict[str, int]:
        s = self.ctl.stats
        return {"error_frames": s.error_frames, "remote_frames": s.remote_frames, "unknown_id": s.unknown_id, "malformed": s.malformed,
                "implausible": sum(d.implausible for d in self.ctl.devices), "listener_errors": s.listener_errors,
                "receive_errors": s.receive_errors}

    def _receive_alive(self) -> bool:
        notifier = self.ctl.network.notifier if self.ctl.network is not None else None
        return notifier is not None and all(t.is_alive() for t in getattr(notifier, "_readers", []) if hasattr(t, "is_alive"))

    def _check_armed(self, when: str) -> None:
        if self.ctl.supervisor.state != SafetyState.ARMED:
            ev = self.ctl.supervisor.events[-1]
            raise FuzzFailure(f"{when}: supervisor {ev.state.value} ({ev.reason} [{ev.node}]), expected armed")

    # -- one burst --------------------------------------------------------------------------
    def inject(self, burst: list[Frame]) -> None:
        """Send ``burst``, cycle until its frames are counted, check the reaction; re-arm after a stop."""
        ctl, sup = self.ctl, self.ctl.supervisor
        want = Counter(f.expect for f in burst)
        stop_kinds = {f.expect for f in burst} & {EMCY_STOP, NMT_STOP}
        muted = []
        for f in burst:
            if f.expect == NMT_STOP:  # the node's next real heartbeat would restore its state before the cycle sees it
                node = next(v for v in self.robot.nodes if v.node_id == f.arbitration_id - p.HEARTBEAT_BASE)
                node.mute_heartbeat(True)
                muted.append(node)
        before = self.counters()
        events_before = len(sup.events)
        try:
            for f in burst:
                self.inject_bus.send(f.message(), timeout=1.0)
            deadline = time.monotonic() + self.wait
            while True:
                ctl.step()
                now = self.counters()
                got = {k: now[k] - before[k] for k in COUNTERS}
                counted = all(got[k] == want.get(k, 0) for k in COUNTERS)
                if any(got[k] > want.get(k, 0) for k in COUNTERS):
                    break
                if counted and (not stop_kinds or sup.stopped):
                    ctl.step()  # one more cycle: a stop's commands go out, a late EMCY is read
                    break
                if time.monotonic() > deadline:
                    break
        finally:
            for node in muted:
                node.mute_heartbeat(False)
        now = self.counters()
        got = {k: now[k] - before[k] for k in COUNTERS}
        problems = [f"{k}: counted {got[k]}, expected {want.get(k, 0)}" for k in COUNTERS if got[k] != want.get(k, 0)]
        for k in ("listener_errors", "receive_errors"):
            if now[k] != before[k]:
                problems.append(f"{k} rose by {now[k] - before[k]}")
        if not self._receive_alive():
            problems.append("the receive thread died")
        new_events = sup.events[events_before:]
        if stop_kinds:
            named = {f.node for f in burst if f.expect in stop_kinds}
            stops = [e for e in new_events if e.state in (SafetyState.FAULT, SafetyState.QUICK_STOP)]
            if not sup.stopped:
                problems.append(f"no safe stop; expected one naming {sorted(named)}")
            elif EMCY_STOP in stop_kinds and sup.state != SafetyState.FAULT:
                problems.append(f"state {sup.state.value} after an EMCY, expected fault")
            elif not any(e.node in named and (e.reason.startswith("EMCY 0x") or e.reason.startswith("NMT state")) for e in stops):
                problems.append(f"stops {[(e.reason, e.node) for e in stops]} name none of {sorted(named)}")
        elif sup.state != SafetyState.ARMED:
            problems.append(f"stopped by garbage: {[(e.reason, e.node) for e in new_events]}")
        self.bursts += 1
        self.frames.update(f.kind for f in burst)
        self.expected.update(want)
        if problems:
            raise FuzzFailure("; ".join(problems) + f" -- burst: {[(f.kind, hex(f.arbitration_id), f.data.hex()) for f in burst]}")
        if stop_kinds:
            self.stops[EMCY_STOP if EMCY_STOP in stop_kinds else NMT_STOP] += 1
            self._rearm()

    def _rearm(self) -> None:
        """The operator after a stop: fault reset, then arm, again until the nodes are fresh."""
        deadline = time.monotonic() + 3.0
        while True:
            self.ctl.reset_faults()
            try:
                self.ctl.arm()
                break
            except (ArmingError, BringUpError) as exc:
                self.rearm_tries += 1
                if time.monotonic() > deadline:
                    raise FuzzFailure(f"could not re-arm after the stop: {exc}") from exc
                for _ in range(5):  # heartbeats are wall-clock: let one come
                    self.ctl.step()
                    time.sleep(0.005)
        self._check_armed("after re-arming")

    def summary(self, seconds: float) -> dict[str, Any]:
        c = self.counters()
        return {
            "frames": sum(self.frames.values()), "bursts": self.bursts, "seconds": round(seconds, 1),
            "frames_by_kind": dict(sorted(self.frames.items())), "expected": {k: self.expected.get(k, 0) for k in REACTIONS},
            "counted": {k: c[k] for k in COUNTERS}, "listener_errors": c["listener_errors"], "receive_errors": c["receive_errors"],
            "stops": {"emcy": self.stops[EMCY_STOP], "nmt": self.stops[NMT_STOP]}, "rearm_retries": self.rearm_tries,
            "frames_received_in_all": self.ctl.stats.received,
        }


def fuzz(frames: int, seed: int = 0, channel: str | None = None, max_burst: int = 12) -> dict[str, Any]:
    """Inject at least ``frames`` frames in bursts drawn by hypothesis (seeded: the same seed
    gives the same bursts); raises FuzzFailure (hypothesis's shrunk burst) at the first
    burst that gets the wrong reaction. Returns the harness's summary."""
    from hypothesis import HealthCheck, Phase, given, settings
    from hypothesis import seed as hypothesis_seed

    channel = channel or f"fuzz_{seed}_{time.monotonic_ns()}"
    t0 = time.monotonic()
    with FuzzHarness(channel) as h:
        bursts = burst_strategy(h.table, h.config, max_burst)
        rounds = 0
        while sum(h.frames.values()) < frames:
            left = frames - sum(h.frames.values())

            @hypothesis_seed(seed * 1000 + rounds)
            @settings(max_examples=max(10, left // 8), deadline=None, database=None, phases=(Phase.generate,),  # no shrinking: the harness has state
                      suppress_health_check=list(HealthCheck))
            @given(bursts)
            def one_round(burst: list[Frame]) -> None:
                if sum(h.frames.values()) < frames:
                    h.inject(burst)

            one_round()
            rounds += 1
        return h.summary(time.monotonic() - t0)


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--frames", type=int, default=10_000, help="frames to inject, at least (default: 10000)")
    ap.add_argument("--seed", type=int, default=0, help="hypothesis seed (default: 0)")
    ap.add_argument("--out", default=str(ROOT / "fuzz.json"), help="result file (default: benchmarks/fuzz.json)")


def run(args: argparse.Namespace, command: str) -> int:
    res = measure("fuzz", command, lambda: dict(fuzz(args.frames, args.seed), seed=args.seed), args.out)
    print(f"{res['frames']} frames in {res['bursts']} bursts, {res['seconds']} s: counted {res['counted']}, stops {res['stops']}")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m flipperctl.integration.fuzz", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(ap)
    args = ap.parse_args(argv)
    return run(args, shlex.join([*ap.prog.split(), *(sys.argv[1:] if argv is None else argv)]))


if __name__ == "__main__":
    sys.exit(main())
