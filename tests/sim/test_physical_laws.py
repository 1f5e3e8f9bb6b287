"""The simulator against physical laws (sim/validation.py): each law's simulated value within its tolerance
of what physics expects from robot/'s numbers."""

import json
import math

import pytest

from flipperctl.sim import validation
from flipperctl.sim.validation import LAWS, LawResult, format_table, run_laws
from flipperctl.tools.cli import main

KNOWN_DEFECTS = {
    "tip-pitch-spread": "simulator defect: with the rear flippers loaded (pressed onto the floor behind the robot) the "
    "robot slides at 68 deg on a nose-up slope with belt mu 6 (Coulomb limit 80.5 deg) before it reaches its tipping "
    "angle 79.8 deg; the belt traction at flipper tip contacts does not hold to its friction limit",
    "rest-on-flipper-tips": "simulator defect: standing on four flipper tips pressed 3 deg past the floor at full "
    "torque, tracks stopped, the robot turns 7.8 deg in 3 s on flat ground (the flipper servos chatter at ~0.04 rad/s "
    "and the tip contacts' belt traction turns that into yaw)",
}


def _params():
    for name in LAWS:
        marks = [pytest.mark.xfail(strict=True, reason=KNOWN_DEFECTS[name])] if name in KNOWN_DEFECTS else []
        yield pytest.param(name, marks=marks, id=name)


@pytest.mark.parametrize("name", list(_params()))
def test_law_holds(name):
    results = run_laws([name])
    assert results
    for r in results:
        assert math.isfinite(r.expected) and math.isfinite(r.simulated), r
        assert r.passed, f"{r.law}: expected {r.expected:.4g} ({r.derivation}), simulated {r.simulated:.4g} +- {r.tolerance:.3g} {r.unit}; {r.detail}"


def test_every_law_family_of_the_suite_is_present():
    names = set(LAWS)
    assert {"coulomb-0.5", "coulomb-0.8", "coulomb-1"} <= names
    assert {"tip-roll", "tip-pitch-folded", "tip-pitch-spread"} <= names
    assert {"step-folded", "step-front-up", "step-front-up-rear-down", "stairs-30", "stairs-33", "stairs-steepest"} <= names
    assert "drawbar" in names
    assert {f"convergence-{f}" for f in ("flat", "step_up", "step_down", "stairs_up", "stairs_down", "pallet", "ramp", "trench", "rough")} <= names


def test_step_reach_bound_is_the_foremost_wheel_axle_plus_its_friction_reach():
    from flipperctl.robot import DEFAULT_ROBOT as R

    reach = 0.95 / math.sqrt(1 + 0.95**2)  # sin of the steepest lean of normal plus traction at mu_long
    up = validation.step_reach_bound(R, validation.FRONT_UP)
    folded = validation.step_reach_bound(R, validation.FOLDED)
    assert up == pytest.approx(R.track.wheel_radius + R.flipper.length * math.sin(math.radians(40.0)) + R.flipper.tip_radius * reach)
    assert folded == pytest.approx(R.track.wheel_radius * (1.0 + reach))
    # Nose down by 5 deg lowers the front axle and the flipper's elevation.
    assert validation.step_reach_bound(R, validation.FRONT_UP, base_pitch=math.radians(5.0)) < up


def test_validate_sim_prints_the_table_writes_json_and_fails_when_a_law_fails(tmp_path, monkeypatch, capsys):
    good = LawResult("a law that holds", 1.0, 1.05, 0.1, True, "m", "by construction")
    bad = LawResult("a law that fails", 1.0, 2.0, 0.1, False, "m", "by construction", "measured 2")
    monkeypatch.setattr(validation, "LAWS", {"good": lambda r: [good], "bad": lambda r: [bad]})
    out = tmp_path / "laws.json"
    assert main(["validate-sim", "--law", "good", "--json", str(out)]) == 0
    table = capsys.readouterr().out
    assert "a law that holds" in table and "PASS" in table and "1.050 m" in table
    data = json.loads(out.read_text())
    assert data["laws"][0]["simulated"] == 1.05 and data["command"].startswith("flipper validate-sim")
    assert main(["validate-sim"]) == 1
    table = capsys.readouterr().out
    assert "FAIL" in table and "a law that fails" in table
    assert main(["validate-sim", "--law", "nope"]) == 2


def test_format_table_has_one_row_per_result_and_details_below():
    rows = [LawResult("x", 1.0, 1.0, 0.0, True, "bool", "d1"), LawResult("y", 0.5, 0.4, 0.2, True, "deg", "d2", "m2")]
    plain = format_table(rows).splitlines()
    assert len(plain) == 4 and plain[0].split() == ["law", "expected", "simulated", "tolerance", "pass"]
    detailed = format_table(rows, details=True)
    assert "y: expected d2; m2" in detailed
