"""The policy runs beside the cycle (hardware.policy.PolicyRunner, ProcessPolicyRunner)."""

import numpy as np
import pytest

from flipperctl.hardware.config import TimingConfig
from flipperctl.hardware.errors import HardwareConfigError
from flipperctl.hardware.policy import ConstantPolicy, make_policy_runner
from flipperctl.hardware.virtual.faults import SlowPolicy

ACTION = [0.1, -0.2, 0.3, -0.4, 1.0]
OBS = np.zeros(12, dtype=np.float32)


@pytest.mark.parametrize("where", ["thread", "process"])
def test_a_slow_call_is_answered_once_later_and_a_step_meanwhile_is_an_overrun(where):
    runner = make_policy_runner(SlowPolicy(ConstantPolicy(ACTION), 0.3), where)
    try:
        assert runner.submit(OBS, "first")
        assert runner.take() is None  # still computing: the cycle goes on without it
        assert not runner.submit(OBS, "second") and runner.overruns == 1
        assert runner.wait(10.0)
        assert runner.submit(OBS, "third")  # a finished call leaves the policy free, its answer taken or not
        tag, action, seconds = runner.take()  # (the third call is still running)
        assert tag == "first" and np.allclose(action, ACTION) and seconds >= 0.29
        assert runner.take() is None  # answered once
    finally:
        runner.close()


@pytest.mark.parametrize("where", ["cycle", "thread", "process"])
def test_a_raising_policy_gives_no_action_and_the_runner_goes_on(where):
    runner = make_policy_runner(SlowPolicy(None, 0.0), where)  # calling None raises TypeError
    try:
        for k in range(2):
            assert runner.submit(OBS, k)
            assert runner.wait(10.0)
            assert runner.take()[:2] == (k, None)
    finally:
        runner.close()


def test_in_the_cycle_the_answer_is_there_at_once():
    runner = make_policy_runner(ConstantPolicy(ACTION), "cycle")
    assert runner.submit(OBS, 7)
    tag, action, _ = runner.take()
    assert tag == 7 and np.allclose(action, ACTION)


def test_an_unknown_policy_runner_is_refused():
    with pytest.raises(HardwareConfigError, match="policy_runner"):
        TimingConfig(policy_runner="gpu").validate()
    with pytest.raises(ValueError, match="policy runner"):
        make_policy_runner(ConstantPolicy(ACTION), "gpu")
