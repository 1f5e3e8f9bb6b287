"""Crash faults between the controller's process and the virtual robot's (integration.crash_faults):
each ends in a safe state within three heartbeat periods, logged, with a clear message."""

from __future__ import annotations

import pytest

from flipperctl.integration import crash_faults


# The controller's own death and a frozen robot process take the longest (a process to kill and
# restart, a stall to wait out): `flipper bench faults` runs them with the rest of the matrix.
_LONG = {"kill controller", "freeze robot"}


@pytest.mark.realtime
@pytest.mark.parametrize("scenario", [pytest.param(sc, marks=[pytest.mark.slow] if sc.kind in _LONG else [], id=sc.kind.replace(" ", "_"))
                                      for sc in crash_faults.scenarios()])
def test_crash_ends_in_a_safe_state_within_three_heartbeat_periods(scenario, tmp_path):
    r = crash_faults.run_scenario(scenario, workdir=tmp_path)
    assert r["passed"], (r["checks"], r["crash"])
    assert 0.0 <= r["reaction_s"] <= 3 * crash_faults.crash_config().timing.heartbeat_period
    assert r["message"]


def test_fault_matrix_includes_the_crash_scenarios():
    import inspect

    from flipperctl.integration import fault_matrix

    assert "crash_faults" in inspect.getsource(fault_matrix.run)
    assert {sc.kind for sc in crash_faults.scenarios()} == {"kill robot", "kill controller", "freeze robot", "drop bridge"}


def test_crash_config_stops_within_three_periods_by_construction():
    t = crash_faults.crash_config().timing
    # worst case: the last heartbeat a period before the crash, then the consumer timeout
    assert t.heartbeat_period + t.heartbeat_timeout <= 3 * t.heartbeat_period + 1e-9
