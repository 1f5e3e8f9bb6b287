"""The policy runs beside the cycle (hardware.policy.PolicyRunner, ProcessPolicyRunner)."""

import numpy as np
import pytest

from flipperctl.hardware.config import TimingConfig
from flipperctl.hardware.errors import HardwareConfigError
from flipperctl.hardware.policy import make_policy_runner
from flipperctl.hardware.virtual.faults import SlowPolicy
from flipperctl.policies.runtime.simple import ConstantPolicy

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


class _ReportsItsNiceness:
    """A policy whose action is its own process's nice level (os.nice(0) reads it)."""

    def __call__(self, obs):
        import os

        return np.array([os.nice(0)] * 5, dtype=np.float32)


def test_the_policy_process_runs_below_the_controller():
    # Where SCHED_FIFO is refused, only the nice level keeps a busy policy off the cycle's CPU.
    import os

    runner = make_policy_runner(_ReportsItsNiceness(), "process", nice=TimingConfig().policy_nice)
    try:
        assert runner.submit(OBS, 0) and runner.wait(30.0)
        _, action, _ = runner.take()
        assert action[0] == min(19, os.nice(0) + TimingConfig().policy_nice) and TimingConfig().policy_nice > 0
    finally:
        runner.close()


@pytest.mark.parametrize("nice", [-1, 20, 2.5])
def test_a_policy_nice_level_out_of_range_is_refused(nice):
    with pytest.raises(HardwareConfigError, match="policy_nice"):
        TimingConfig(policy_nice=nice).validate()
