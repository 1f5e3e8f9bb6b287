"""Where the policy runs beside the control cycle: a thread, a process of its own, or in place.

The policy interface (``Policy``, flipperctl.policies.runtime.interface) and the
simple policies (hold, constant, sweep: flipperctl.policies.runtime.simple) live in
``flipperctl.policies.runtime`` (numpy only); an exported policy comes from
``flipperctl.policies.runtime.registry``.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import threading
import time
from typing import Any

import numpy as np

from ..policies.runtime.interface import Policy

__all__ = ["PolicyRunner", "ProcessPolicyRunner", "make_policy_runner"]

logger = logging.getLogger(__name__)


class PolicyRunner:
    """Calls the policy beside the control cycle, in a thread of its own, so a slow
    policy delays its own targets, not the cycle: SYNC, TPDOs and RPDOs keep their
    rate and the set-points keep flowing from the trajectory towards the last targets
    (as ros2_control keeps heavy work out of the real-time loop).

    ``submit`` hands over one observation, or returns False while the previous
    call still runs (a policy overrun: that control step is skipped). ``take``
    returns the finished call, once, as ``(tag, action or None, seconds)``;
    ``None`` as the action means the policy raised (logged); an answer not taken
    before a newer call finishes gives way to the newer one. ``threaded=False``
    calls the policy inside ``submit`` (lockstep runs: the result does not depend
    on thread timing).
    """

    def __init__(self, policy: Policy, threaded: bool = True) -> None:
        self.policy = policy
        self.threaded = threaded
        self.overruns = 0
        self._cond = threading.Condition()
        self._job: tuple[Any, np.ndarray] | None = None
        self._result: tuple[Any, np.ndarray | None, float] | None = None
        self._busy = False
        self._closed = False
        self._thread: threading.Thread | None = None

    def _call(self, obs: np.ndarray) -> tuple[np.ndarray | None, float]:
        raw, error, seconds = _call_policy(self.policy, obs)
        if error is not None:
            logger.error("policy raised %s", error)
        return raw, seconds

    @property
    def busy(self) -> bool:
        with self._cond:
            return self._busy

    def submit(self, obs: np.ndarray, tag: Any = None) -> bool:
        with self._cond:
            if self._closed:
                raise RuntimeError("policy runner is closed")
            if self._busy:
                self.overruns += 1
                return False
            if not self.threaded:
                self._result = (tag, *self._call(obs))
                return True
            self._busy = True
            self._job = (tag, obs)
            if self._thread is None:
                # A daemon: a policy that never returns must not keep the process alive.
                self._thread = threading.Thread(target=self._loop, name="policy", daemon=True)
                self._thread.start()
            self._cond.notify()
            return True

    def take(self) -> tuple[Any, np.ndarray | None, float] | None:
        with self._cond:
            result, self._result = self._result, None
            return result

    def wait(self, timeout: float | None = None) -> bool:
        """Until the running call (if any) has finished; False on timeout."""
        with self._cond:
            return self._cond.wait_for(lambda: not self._busy, timeout)

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def _loop(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._job is not None or self._closed)
                if self._job is None:
                    return
                (tag, obs), self._job = self._job, None
            raw, seconds = self._call(obs)
            with self._cond:
                self._result = (tag, raw, seconds)
                self._busy = False
                self._cond.notify_all()
                if self._closed:
                    return


def _call_policy(policy: Policy, obs: np.ndarray) -> tuple[np.ndarray | None, str | None, float]:
    """One call: (action, None, seconds), or (None, the exception, seconds) if the policy raised."""
    t0 = time.perf_counter()
    try:
        raw, error = policy(obs), None
    except Exception as exc:  # noqa: BLE001 - a failing policy must not stop the loop; the cycle holds
        raw, error = None, f"{type(exc).__name__}: {exc}"
    return raw, error, time.perf_counter() - t0


def _serve(conn: Any, policy: Policy, nice: int = 0) -> None:
    """The policy process: answer observations until told to stop (None) or orphaned."""
    try:  # under SCHED_FIFO the parent's policy is inherited: give it up, the cycle must preempt us
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        pass
    if nice > 0:  # without SCHED_FIFO, too: a busy policy loses the CPU to the cycle, never the reverse
        os.nice(nice)
    conn.send("ready")
    while True:
        try:
            obs = conn.recv()
        except (EOFError, OSError):
            return
        if obs is None:
            return
        conn.send(_call_policy(policy, obs))


class ProcessPolicyRunner:
    """:class:`PolicyRunner`'s interface, with the policy in a process of its own
    (spawned, so nothing of the controller's threads or bus is inherited). Its own
    interpreter: a CPU-bound policy never holds the cycle's GIL, and at normal
    scheduling it is preempted whenever the (SCHED_FIFO) cycle is runnable. The
    policy object is pickled into it; its answers cost a pipe round trip."""

    def __init__(self, policy: Policy, start_timeout: float = 60.0, nice: int = 0) -> None:
        self.overruns = 0
        self._tag: Any = None
        self._busy = False
        self._ready: tuple[Any, np.ndarray | None, float] | None = None  # received, not taken yet
        self._dead_reported = False
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child, policy, nice), name="flipper-policy", daemon=True)
        self._proc.start()
        child.close()
        if not self._conn.poll(start_timeout):
            self.close()
            raise RuntimeError(f"the policy process did not start within {start_timeout:.0f} s")
        try:
            self._conn.recv()
        except EOFError:
            self.close()
            raise RuntimeError(f"the policy process exited at start (exit code {self._proc.exitcode}); "
                               "can the policy be pickled and imported in a fresh interpreter?") from None

    @property
    def busy(self) -> bool:
        return self._busy

    def _collect(self) -> None:
        """Receive a finished call's answer, if there is one (the newest answer wins)."""
        if not self._busy or not self._conn.poll():
            return
        self._busy = False
        try:
            raw, error, seconds = self._conn.recv()
        except (EOFError, OSError):
            self._report_dead()
            raw, error, seconds = None, None, float("nan")
        if error is not None:
            logger.error("policy raised %s", error)
        self._ready = (self._tag, raw, seconds)

    def submit(self, obs: np.ndarray, tag: Any = None) -> bool:
        self._collect()  # a call that has just finished leaves the policy free
        if self._busy:
            self.overruns += 1
            return False
        try:
            self._conn.send(np.asarray(obs, dtype=np.float32))
        except (BrokenPipeError, OSError):
            self._report_dead()
            return False
        self._busy, self._tag = True, tag
        return True

    def take(self) -> tuple[Any, np.ndarray | None, float] | None:
        self._collect()
        answer, self._ready = self._ready, None
        return answer

    def wait(self, timeout: float | None = None) -> bool:
        return not self._busy or self._conn.poll(timeout)

    def _report_dead(self) -> None:
        if not self._dead_reported:
            logger.error("the policy process is gone (exit code %s): flipper targets are held", self._proc.exitcode)
            self._dead_reported = True

    def close(self) -> None:
        try:
            self._conn.send(None)
        except (BrokenPipeError, OSError):
            pass
        self._proc.join(1.0)
        if self._proc.is_alive():  # a policy stuck in a long call
            self._proc.terminate()
            self._proc.join(1.0)
        self._conn.close()


def make_policy_runner(policy: Policy, where: str, nice: int = 0) -> "PolicyRunner | ProcessPolicyRunner":
    """``where``: "process", "thread" (hardware.config.POLICY_RUNNERS) or "cycle" (in place, lockstep);
    ``nice``: how much lower the policy process runs than the controller (timing.policy_nice)."""
    if where == "process":
        return ProcessPolicyRunner(policy, nice=nice)
    if where in ("thread", "cycle"):
        return PolicyRunner(policy, threaded=where == "thread")
    raise ValueError(f"policy runner must be 'process', 'thread' or 'cycle'; got {where!r}")

