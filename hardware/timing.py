"""Cycle timing: a fixed-rate scheduler and the timing report.

The scheduler sleeps until shortly before each deadline, then busy-waits the
last ``spin`` seconds (``time.sleep`` overshoots by ~0.1 ms here).  The report
gives the period jitter (|actual period - nominal|), the lateness of each wake-up,
overruns (a cycle that ended after the next deadline) and the latency from the
last TPDO received to the RPDOs sent.
"""

from __future__ import annotations

import time
from array import array
from dataclasses import dataclass, field

import numpy as np


class RateScheduler:
    """Deadlines at ``period`` intervals on ``time.perf_counter``."""

    def __init__(self, period: float, spin: float = 0.0004) -> None:
        self.period = period
        self.spin = spin
        self.next = time.perf_counter()
        self.overruns = 0
        self.skipped = 0

    def wait(self) -> float:
        """Sleep until the next deadline; returns the wake-up time."""
        target = self.next
        remaining = target - time.perf_counter()
        if remaining > self.spin:
            time.sleep(remaining - self.spin)
        while time.perf_counter() < target:
            pass
        return time.perf_counter()

    def advance(self) -> None:
        """Call after a cycle's work: moves the deadline, counting overruns."""
        self.next += self.period
        now = time.perf_counter()
        if now > self.next:
            self.overruns += 1
            if now - self.next > self.period:  # more than a whole cycle late: re-phase
                missed = int((now - self.next) / self.period)
                self.skipped += missed
                self.next += missed * self.period


@dataclass
class TimingStats:
    """Per-cycle samples (seconds) gathered by the control loop (8 bytes per cycle and series)."""

    period: float
    starts: array = field(default_factory=lambda: array("d"))  # perf_counter at each cycle start
    lateness: array = field(default_factory=lambda: array("d"))  # start - deadline
    latency: array = field(default_factory=lambda: array("d"))  # RPDOs sent - last TPDO received
    compute: array = field(default_factory=lambda: array("d"))  # cycle start -> RPDOs sent
    policy: array = field(default_factory=lambda: array("d"))  # one policy call (its own thread when real-time)
    gc_pauses: array = field(default_factory=lambda: array("d"))  # garbage collections: the whole process stands still
    tpdo_timeouts: int = 0  # cycles whose TPDOs were not all in within timing.tpdo_wait
    overruns: int = 0
    skipped: int = 0

    def report(self) -> dict[str, float | int]:
        def pct(x: array | np.ndarray, q: float) -> float:
            return float(np.percentile(x, q) * 1e3) if len(x) else float("nan")

        periods = np.diff(np.asarray(self.starts)) if len(self.starts) > 1 else np.zeros(0)
        jitter = np.abs(periods - self.period)
        return {
            "cycles": len(self.starts),
            "period_ms": self.period * 1e3,
            "period_mean_ms": float(np.mean(periods) * 1e3) if len(periods) else float("nan"),
            "jitter_p50_ms": pct(jitter, 50),
            "jitter_p99_ms": pct(jitter, 99),
            "jitter_max_ms": float(np.max(jitter) * 1e3) if len(jitter) else float("nan"),
            "lateness_p99_ms": pct(self.lateness, 99),
            "latency_p50_ms": pct(self.latency, 50),
            "latency_p99_ms": pct(self.latency, 99),
            "latency_max_ms": float(np.max(self.latency) * 1e3) if len(self.latency) else float("nan"),
            "compute_p99_ms": pct(self.compute, 99),
            "policy_p50_ms": pct(self.policy, 50),
            "policy_p99_ms": pct(self.policy, 99),
            "overruns": self.overruns,
            "skipped_cycles": self.skipped,
            "tpdo_timeouts": self.tpdo_timeouts,
            "gc_collections": len(self.gc_pauses),
            "gc_pause_max_ms": float(np.max(self.gc_pauses) * 1e3) if len(self.gc_pauses) else 0.0,
        }


def set_realtime_priority(priority: int) -> bool:
    """SCHED_FIFO at ``priority`` (1-99) for the calling thread and the threads it
    starts afterwards (call it before opening the bus).  Returns False (with the
    scheduling unchanged) where the OS refuses; 0 does nothing."""
    import logging
    import os

    if priority <= 0:
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(min(99, priority)))
    except (AttributeError, PermissionError, OSError) as exc:
        logging.getLogger(__name__).warning("SCHED_FIFO %d refused (%s); running with normal scheduling", priority, exc)
        return False
    return True
