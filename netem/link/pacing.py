"""Precise loop pacing on the monotonic clock, and loop-timing statistics.

docs/architecture.md (measured here): ``time.sleep`` to a deadline is ~0.1 ms late at
p50 (less with 1 ns timer slack, which the pacer asks for), selector/asyncio timeouts round up to whole milliseconds. So we sleep
until ``spin`` before the deadline and busy-wait the rest (p50 ~10 µs). The
deadlines are fixed multiples of the period from the start, so sample times
stay on a regular grid; a tick that starts more than a period late is an
overrun and the missed deadlines are skipped, not replayed in a burst.
"""
from __future__ import annotations

import ctypes
import os
import time

import numpy as np


def tighten_timer_slack() -> bool:
    """Ask the kernel for 1 ns timer slack (default 50 µs) so sleeps and select() wake on time."""
    try:
        return ctypes.CDLL(None, use_errno=True).prctl(29, 1, 0, 0, 0) == 0   # PR_SET_TIMERSLACK
    except (OSError, AttributeError):
        return False


def sleep_until(deadline_ns: int, spin_ns: int = 200_000, clock=time.monotonic_ns) -> int:
    """Return at ``deadline_ns`` (monotonic) as precisely as a Python thread can; returns now."""
    remaining = deadline_ns - clock()
    if remaining > spin_ns:
        time.sleep((remaining - spin_ns) / 1e9)
    now = clock()
    while now < deadline_ns:
        now = clock()
    return now


#: The most periods a late tick catches up on (50 ms): a longer gap is a stopped process, not a late one.
MAX_CATCH_UP = 50


def periods_since(last: float | None, now: float, dt: float) -> int:
    """How many periods of ``dt`` a tick at ``now`` covers since the one at ``last`` (s): 1 on time,
    more after an overrun (at most MAX_CATCH_UP), 1 for the first tick. A simulated device or arm
    steps its physics this many times, so its dynamics keep real time when the process runs late."""
    if last is None:
        return 1
    return min(MAX_CATCH_UP, max(1, round((now - last) / dt)))


class LoopStats:
    """Period error (lateness of each tick against its deadline) and each tick's work (what the side
    did between waking and waiting again: what a loop overruns by) in bounded rings."""

    def __init__(self, rate_hz: float, keep: int = 1 << 20):
        self.rate_hz = rate_hz
        self.err_us = np.zeros(keep, dtype=np.float32)
        self.work_us = np.zeros(keep, dtype=np.float32)
        self.n = 0
        self.n_work = 0
        self.overruns = 0
        self.ticks = 0

    def add(self, lateness_us: float) -> None:
        self.err_us[self.n % len(self.err_us)] = lateness_us
        self.n += 1
        self.ticks += 1

    def add_work(self, work_us: float) -> None:
        self.work_us[self.n_work % len(self.work_us)] = work_us
        self.n_work += 1

    def summary(self) -> dict:
        return {"rate_hz": self.rate_hz, "ticks": self.ticks,
                "period_error_us": _percentiles(self.err_us[: min(self.n, len(self.err_us))]),
                "work_us": _percentiles(self.work_us[: min(self.n_work, len(self.work_us))]),
                "overruns": self.overruns}


def _percentiles(e: np.ndarray) -> dict:
    if e.size == 0:
        return {"p50": None, "p99": None, "max": None}
    return {"p50": float(np.percentile(e, 50)), "p99": float(np.percentile(e, 99)), "max": float(e.max())}


class Pacer:
    """Yields tick deadlines at ``rate_hz``; ``wait()`` sleeps then spins to the next one."""

    def __init__(self, rate_hz: float, clock=time.monotonic_ns, spin_ns: int = 200_000):
        tighten_timer_slack()
        self.period_ns = int(round(1e9 / rate_hz))
        self.clock = clock
        self.spin_ns = spin_ns
        self.start_ns = clock()
        self.k = 0
        self.stats = LoopStats(rate_hz)

    def wait(self) -> int:
        """Block until the next deadline; returns that deadline (the tick's nominal time, ns)."""
        deadline = self.start_ns + self.k * self.period_ns
        now = self.clock()
        if now - deadline > self.period_ns:          # overrun: skip the missed ticks
            skipped = (now - deadline) // self.period_ns
            self.stats.overruns += 1
            self.k += int(skipped)
            deadline = self.start_ns + self.k * self.period_ns
        now = sleep_until(deadline, self.spin_ns, self.clock)
        self.stats.add((now - deadline) / 1e3)
        self.k += 1
        return deadline


def try_realtime(priority: int = 10) -> str:
    """Ask for SCHED_FIFO; returns a sentence saying what happened (never raises)."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return f"SCHED_FIFO priority {priority}"
    except (AttributeError, PermissionError, OSError) as exc:
        return f"SCHED_FIFO not permitted ({exc.__class__.__name__}: {exc}); running SCHED_OTHER"
