"""Fuzzed frames against the armed controller (integration.fuzz): every bad frame counted,
none crashes the receive path or the cycle, and each gets the reaction the fault matrix
calls for (garbage ignored, a drive's EMCY a safe stop)."""

from __future__ import annotations

import pytest

from flipperctl.hardware import protocol as p
from flipperctl.integration.fuzz import COUNTERS, EMCY_STOP, IGNORED, Frame, FuzzFailure, FuzzHarness, fuzz


def _check(summary: dict, frames: int) -> None:
    assert summary["frames"] >= frames
    assert summary["counted"] == {k: summary["expected"][k] for k in COUNTERS}, summary
    assert summary["listener_errors"] == 0 and summary["receive_errors"] == 0
    # Every kind of bad frame was among them, or the property tested less than it says.
    assert all(summary["expected"][k] > 0 for k in COUNTERS), summary["expected"]
    assert summary["stops"]["emcy"] > 0 and summary["stops"]["nmt"] > 0, summary["stops"]


def test_a_few_hundred_fuzzed_frames_are_counted_and_get_their_reaction():
    summary = fuzz(300, seed=0)
    _check(summary, 300)


@pytest.mark.slow
def test_ten_thousand_fuzzed_frames_are_counted_and_get_their_reaction():
    summary = fuzz(10_000, seed=1)
    _check(summary, 10_000)


def test_the_harness_notices_a_wrong_reaction(config):
    emcy = bytes([0x10, 0x23]) + bytes(6)  # 0x2310 over-current from node 1: a safe stop
    with FuzzHarness(config.bus.channel) as h:
        h.inject([Frame("EMCY, error", EMCY_STOP, p.EMCY_BASE + 1, emcy, node="front_left")])  # re-armed after it
        with pytest.raises(FuzzFailure, match="stopped by garbage"):
            h.inject([Frame("claimed harmless", IGNORED, p.EMCY_BASE + 1, emcy, node="front_left")])
    with FuzzHarness(config.bus.channel + "_2") as h:
        with pytest.raises(FuzzFailure, match="unknown_id: counted 0, expected 1"):
            h.inject([Frame("claimed unknown", "unknown_id", p.HEARTBEAT_BASE + 1, bytes([p.NMT_OPERATIONAL]))])


def test_the_fuzz_table_shows_what_the_frames_called_for_beside_what_was_counted():
    from flipperctl.integration.benchmark_report import render_fuzz

    counted = {"error_frames": 3, "remote_frames": 4, "unknown_id": 5, "malformed": 6, "implausible": 7}
    res = {"frames": 40, "bursts": 9, "seed": 2, "seconds": 1.5, "frames_by_kind": {"error frame": 3},
           "expected": {**counted, "ignored": 8, "emcy_stop": 2, "nmt_stop": 1}, "counted": dict(counted, malformed=5),
           "listener_errors": 0, "receive_errors": 0, "stops": {"emcy": 2, "nmt": 1}}
    rec = {"command": "flipper bench fuzz --frames 40", "date": "2030-01-02 03:04 UTC", "load_average": {"start": 1.0, "end": 2.0},
           "machine": {"cpus": 4, "python": "3.11.0", "platform": "TestOS", "processor": "x86_64"}, "results": res}
    text = "\n".join(render_fuzz(rec))
    assert "40 random and mutated frames (hypothesis, seed 2) in 9 bursts" in text
    assert "| counting as malformed (wrong length, impossible NMT state) | 6 | 5 counted |" in text
    assert "| a safe stop, FAULT, naming the node (EMCY of an error) | 2 | 2 bursts stopped |" in text
    assert "Command: `flipper bench fuzz --frames 40`" in text
