"""The policy path over CAN frames only, on the simulator-backed virtual robot.

A fast subset: end to end on a few seeds, the main faults.  The full matrix is
integration/fault_matrix.py and the agreement study integration/agreement.py (results in
BENCHMARKS.md).
"""

import sys

import numpy as np
import pytest

from flipperctl.hardware.config import HardwareConfig
from flipperctl.hardware.virtual.faults import FaultSpec, NaNPolicy, SlowPolicy
from flipperctl.policies.learning.evaluation import make_eval_env, resolve_policy, run_episode
from flipperctl.robot import DEFAULT_ROBOT
from flipperctl.integration.over_can import once_after_cycle, run_over_can
from flipperctl.integration.fault_matrix import ONSET, Scenario, log_check, run_scenario

POLICY = "shipped"


@pytest.mark.parametrize("policy, terrain, difficulty, seed",
                         [(POLICY, "stairs_up", 0.4, 0), ("shipped-td3-ensemble", "step_up", 0.5, 2),
                          # the longest episode of the three (10 s here): with -m slow, to keep `make test` in its budget
                          pytest.param(POLICY, "mixed", 0.5, 3, marks=pytest.mark.slow)])
def test_over_can_matches_the_simulator_episode(policy, terrain, difficulty, seed):
    env = make_eval_env(terrain, (difficulty, difficulty))
    try:
        sim = run_episode(env, resolve_policy(policy, env), seed)
    finally:
        env.close()
    can_rec = run_over_can(policy, terrain, difficulty, seed)
    assert can_rec["success"] == sim["success"]
    assert not can_rec["safety_stopped"]
    if sim["success"]:
        assert can_rec["time_to_goal"] == pytest.approx(sim["time_to_goal"], rel=0.1)
    assert abs(can_rec["max_abs_pitch"] - sim["max_abs_pitch"]) < np.radians(5)


def _scenario(name, expect, faults=None, **kw):
    return run_scenario(Scenario(name, expect, faults, **kw), POLICY, max_seconds=ONSET + 2.0)


@pytest.mark.realtime
def test_silenced_drive_stops_every_drive_within_three_heartbeat_periods():
    r = _scenario("silence", "stop", FaultSpec(start=ONSET, silence_node=1), names=("front_left",))
    assert r["checks"]["safe stop"] and r["checks"]["message names the fault"], r
    assert r["reaction_s"] <= 0.3, r["reaction_s"]
    assert r["checks"]["flippers within soft limits"] and r["checks"]["CAN log complete"], r["checks"]


@pytest.mark.realtime
def test_half_the_frames_lost_is_a_safe_stop_that_names_its_cause():
    # Under load a drive can fault (the controller's heartbeat lost) before the controller
    # sees four stale TPDOs, and its EMCY be lost: the stop then says "drive ... FAULT", and
    # the error code read by SDO, tried until an answer gets through, names the cause.
    # The reaction time is the silenced-drive test's and the fault matrix's to check: on a
    # loaded machine late cycles stretch it, whatever the loss does.
    r = _scenario("drop50", "stop", FaultSpec(start=ONSET, drop=0.5, direction="both"), names=("heartbeat", "stale"))
    checks = {k: v for k, v in r["checks"].items() if not k.startswith("stop within")}
    assert all(checks.values()), [checks, r["message"]]
    drive_faults = [e for e in r["stop_events"] if e["to"] == "fault" and e["reason"].startswith("drive")]
    assert all(e["cause"] and e["cause"].startswith("error code 0x") for e in drive_faults), drive_faults


@pytest.mark.realtime
def test_a_drive_fault_whose_emcy_and_tpdo2_are_lost_stops_with_its_cause():
    from flipperctl.integration.fault_matrix import scenarios

    sc = next(s for s in scenarios() if "EMCY and TPDO2 lost" in s.name)
    r = run_scenario(sc, POLICY, max_seconds=ONSET + 1.0)
    assert r["checks"]["safe stop"] and "over-current" in r["message"], r
    assert any(x["node"] == "front_left" and x["code"] == "0x2310" for x in r["fault_cause_reads"]), r["fault_cause_reads"]


@pytest.mark.realtime
def test_frozen_imu_is_detected_and_stops_the_robot():
    r = _scenario("freeze", "stop", FaultSpec(start=ONSET, freeze_node=10), names=("frozen",))
    assert r["checks"]["safe stop"] and "frozen" in r["message"], r


@pytest.mark.realtime
def test_malformed_frames_are_counted_dropped_and_survived():
    rec = run_over_can(POLICY, "flat", 0.0, 0, max_seconds=4.0, faults=FaultSpec(wrong_length=0.02), realtime=True)
    assert rec["frames_final"]["malformed"] > 0
    stops = [e for e in rec["report"]["safety"]["events"] if e["to"] in ("quick_stop", "fault")]
    if stops:  # dropped frames can add up to a lost heartbeat (two in a row): a stop that names it
        assert any(w in stops[0]["reason"] for w in ("heartbeat", "stale")), stops
    else:  # otherwise the loop ran the whole time
        assert rec["report"]["timing"]["cycles"] >= 350


def test_nan_actions_are_held_and_the_robot_stays_within_its_soft_limits():
    rec = run_over_can(POLICY, "flat", 0.0, 0, max_seconds=6.0, policy_wrapper=lambda p: NaNPolicy(p, after=20))
    assert rec["report"]["safety"]["invalid_actions"] > 50
    assert not rec["safety_stopped"]
    f = DEFAULT_ROBOT.flipper
    assert min(rec["flipper_min"]) >= f.soft_lower_limit and max(rec["flipper_max"]) <= f.soft_upper_limit


def test_log_check_notices_a_missing_frame(tmp_path):
    import time

    import can

    t0 = time.time()  # BLF stores a wall-clock start time: use realistic time stamps
    msgs = [can.Message(arbitration_id=0x181, data=[k], timestamp=t0 + 0.01 * k) for k in range(5)]
    path = tmp_path / "x.blf"  # BLF keeps absolute time stamps (ASC stores them relative)
    with can.Logger(str(path)) as w:
        for m in msgs[:2] + msgs[3:]:
            w(m)
    ok, logged, seen = log_check(path, msgs)
    assert not ok and logged == 4 and seen == 5


@pytest.mark.realtime
def test_operator_retries_a_refused_re_arm(monkeypatch):
    # After the fault clears, the first re-arm is refused (as when a node's next
    # heartbeat is still due): reset_faults has left the supervisor DISARMED, not
    # stopped, and the operator must keep trying. This once ended the run unarmed.
    from flipperctl.hardware import ArmingError, FlipperController
    from flipperctl.integration.fault_matrix import scenarios

    calls = {"n": 0}
    arm = FlipperController.arm

    def refuse_first_re_arm(self):
        calls["n"] += 1
        if calls["n"] == 2:
            raise ArmingError(["test: refused once"])
        return arm(self)

    monkeypatch.setattr(FlipperController, "arm", refuse_first_re_arm)
    sc = next(s for s in scenarios() if s.expect == "recover")
    r = run_scenario(sc, "baseline", max_seconds=ONSET + 6.0)  # the fault clears at ONSET + 1 s; the goal is the matrix's to check
    assert r["arm_refusals"] == ["cannot arm: test: refused once"]
    # The operator re-arms once after the refusal. Whether the run then
    # reaches the goal depends on late EMCYs from the fault window, which can stop it a
    # second time after this artificial, instant refusal: the matrix checks the goal.
    assert r["checks"]["re-armed after the fault cleared"], r["checks"]
    assert r["checks"]["safe stop"] and r["checks"]["flippers within soft limits"], r["checks"]


def test_agreement_table_names_the_shipped_policy_it_measured():
    from flipperctl.integration.benchmark_report import render_agreement

    def result(suite, policy):
        return {"suite": suite, "policy": policy, "seeds": 2, "sim_success_rate": 0.5, "can_success_rate": 0.5,
                "difference_points": 0.0, "disagreements": [], "sim_resampled_success_rate": 0.5, "noise_flips": 0,
                "episodes": []}

    def rec(results):
        return {"command": "flipper bench agreement", "date": "today", "load_average": {"start": 1.0, "end": 1.0},
                "machine": {"cpus": 2, "python": "3", "platform": "test", "processor": "x86_64"}, "results": results}

    text = "\n".join(render_agreement(rec([result("nominal", "shipped"), result("shifted", "shipped")])))
    assert text.count("Policy `shipped`: policies/shipped/td3_mixed") == 1
    assert "Policy `" not in "\n".join(render_agreement(rec([result("nominal", "out/my_policy")])))


def _first_run_that_passes(run, failures, attempts: int = 3) -> dict:
    """Real-time runs share this machine's two cores between the controller, the virtual
    robot's threads (in the same process), the policy process and whatever else runs: a
    moment of the machine's load can end one run late or stopped. The property holds if
    one of ``attempts`` runs shows it; every failed run is reported. (The thread-runner
    test below shows a design that cannot keep the rate failing the same check.)"""
    seen = []
    for _ in range(attempts):
        rec = run()
        problems = failures(rec)
        if not problems:
            return rec
        seen.append(problems)
    pytest.fail(f"no run of {attempts} passed: {seen}")


def _slow_policy_failures(rec: dict) -> list:
    report = rec["report"]
    timing = report["timing"]
    checks = {
        "no safety stop": not rec["safety_stopped"],
        "overruns counted": report["policy_overruns"] > 0,  # steps the policy was still busy at: skipped, counted
        "every answer used": report["policy_answers"] >= report["policy_steps"] - 1 >= 20,
        "cycle kept its rate": _cycle_kept_its_rate(timing),
        "policy took its 60 ms": timing["policy_p50_ms"] >= 59.0,
    }
    failed = [name for name, ok in checks.items() if not ok]
    if failed:
        # What the receive path saw: a TPDO that stopped coming, was dropped as implausible or
        # made a listener raise (a stale TPDO2 with a fresh TPDO1 is one way this fails).
        return [failed, report["safety"]["events"], report["implausible_tpdos"], rec["frames_final"], timing]
    return []


@pytest.mark.realtime
def test_a_policy_slower_than_its_control_period_delays_its_targets_not_the_cycle():
    # 60 ms per call, busy-waiting (holding its interpreter's GIL), at a 50 ms control period.
    _first_run_that_passes(
        lambda: run_over_can(POLICY, "flat", 0.0, 0, max_seconds=5.0, policy_wrapper=lambda p: SlowPolicy(p, 0.06), realtime=True),
        _slow_policy_failures)


def _cycle_kept_its_rate(timing: dict) -> bool:
    # On average, and without losing whole cycles. Single cycles that end late are the machine's
    # load (two cores shared with a busy-waiting policy process; on a slow idle machine 10-18% of
    # cycles), so they are bounded loosely. The same policy in a thread of the cycle (the test
    # below) gave period 14 ms, 40% of cycles skipped, 85% late.
    return (timing["period_mean_ms"] <= 1.05 * timing["period_ms"]
            and timing["skipped_cycles"] <= 0.05 * timing["cycles"]
            and timing["overruns"] <= 0.5 * timing["cycles"])


@pytest.mark.realtime
def test_a_slow_policy_in_a_thread_of_the_cycle_stalls_it_and_the_rate_check_sees_it():
    # The same policy in a thread of the controller's process holds the GIL while it busy-waits:
    # what the process runner exists for, and proof that the check above can fail.
    import dataclasses

    from flipperctl.hardware.config import HardwareConfig

    cfg = HardwareConfig()
    cfg = dataclasses.replace(cfg, timing=dataclasses.replace(cfg.timing, policy_runner="thread"))
    # How often a busy thread hands the GIL over depends on the machine's load (on a loaded
    # machine the cycle thread got it back every few ms and kept its rate); a 50 ms switch
    # interval makes the starvation the same on any machine.
    interval = sys.getswitchinterval()
    sys.setswitchinterval(0.05)
    try:
        rec = run_over_can(POLICY, "flat", 0.0, 0, max_seconds=3.0, policy_wrapper=lambda p: SlowPolicy(p, 0.06), realtime=True, hardware_config=cfg)
    finally:
        sys.setswitchinterval(interval)
    assert not _cycle_kept_its_rate(rec["report"]["timing"]), rec["report"]["timing"]


def test_the_timing_report_covers_the_drive_loop_only():
    # Bring-up and shut-down cycles are paced by sleeping a period (2-8 ms off): counted
    # in the report, they made the demo's jitter p99 read 2.5 ms where the loop had 0.014.
    rec = run_over_can(POLICY, "flat", 0.0, 0, max_seconds=1.0)
    assert rec["cycles"] == 100
    assert rec["report"]["timing"]["cycles"] == rec["cycles"]


def test_a_full_collection_in_the_drive_loop_scans_only_what_the_loop_allocated():
    # Without the freeze, front_left raises EMCY 0x8130 after a few cycles, its consumer having
    # seen no controller heartbeat for 250 ms: an automatic full collection of the test
    # process's heap stops every thread that long (with 1e6 more objects: 360-650 ms,
    # integration/gc_benchmark.py). The controller freezes what is alive at configure(), so it is never scanned.
    import gc

    ballast = [[i, (i,)] for i in range(300_000)]  # alive before configure, like modules and weights
    frozen = []
    rec = run_over_can(POLICY, "flat", 0.0, 0, max_seconds=1.0,
                       on_cycle=once_after_cycle(10, lambda: (frozen.append(gc.get_freeze_count()), gc.collect())))
    assert frozen[0] > len(ballast)
    assert gc.get_freeze_count() == 0  # cleanup gave the objects back to the collector
    assert rec["cycles"] == 100 and not rec["safety_stopped"]
    timing = rec["report"]["timing"]
    assert timing["gc_collections"] >= 1 and timing["gc_pause_max_ms"] > 0.0
    del ballast


def test_a_whole_process_stall_is_no_lost_controller_heartbeat_to_the_virtual_drives():
    # A real drive's heartbeat consumer runs on its own processor and socketcan sends the
    # controller's heartbeat from the kernel; the virtual drives share the controller's
    # interpreter. A stall of all its threads (here: the GIL held 0.6 s) is not counted against
    # the producer. test_drives_fault_when_controller_heartbeat_is_lost shows that a heartbeat
    # that does stop is still caught within three periods.
    import sys
    import time

    def hold_the_gil():
        interval = sys.getswitchinterval()
        sys.setswitchinterval(1.0)  # no other thread runs until this one waits
        try:
            end = time.monotonic() + 0.6
            while time.monotonic() < end:
                pass
        finally:
            sys.setswitchinterval(interval)

    cfg = HardwareConfig.from_dict({"timing": {"freeze_gc": False}})
    rec = run_over_can(POLICY, "flat", 0.0, 0, max_seconds=1.0, hardware_config=cfg, on_cycle=once_after_cycle(10, hold_the_gil))
    assert rec["cycles"] == 100 and not rec["safety_stopped"], rec["report"]["safety"]["events"]


def test_the_gc_pause_script_refuses_bad_arguments(capsys):
    from flipperctl.integration.gc_benchmark import main

    with pytest.raises(SystemExit) as exc:
        main(["--runs", "0"])
    assert exc.value.code == 2 and "--runs >= 1" in capsys.readouterr().err
