"""Real-time pacing for Python loops: absolute deadlines, lateness statistics, overrun policy.

No rclpy. Used by the sim node's realtime mode and the bridge's paced loops.

- Deadlines are absolute, from a fixed epoch on CLOCK_MONOTONIC: deadline_k = epoch + k * period
  in integer ns, so nothing drifts (never `sleep(period)`). The wait is an absolute
  `clock_nanosleep(TIMER_ABSTIME)` through ctypes (not in the standard library), with a
  `time.sleep` fallback.
- Each tick reports its lateness (wake-up minus deadline) and how many whole periods were missed.
  After a miss the loop skips to the next future deadline (no burst of catch-up iterations); the
  skipped periods are counted.
- `LatenessHistogram` keeps fixed log-spaced bins (no per-tick storage: memory stays flat).
- `OverrunPolicy`: continue / hold / trip, with a startup grace period.
- `request_realtime()` asks for SCHED_FIFO, mlockall, CPU pinning and a frozen, disabled garbage
  collector, and reports what the host actually granted (none of it needs to succeed).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import math
import os
import time
from dataclasses import dataclass, field

CLOCK_MONOTONIC = 1
TIMER_ABSTIME = 1
MCL_CURRENT, MCL_FUTURE = 1, 2


class _Timespec(ctypes.Structure):
    _fields_ = [('tv_sec', ctypes.c_long), ('tv_nsec', ctypes.c_long)]


def _load_libc():
    try:
        libc = ctypes.CDLL(ctypes.util.find_library('c') or 'libc.so.6', use_errno=True)
        libc.clock_nanosleep.argtypes = [
            ctypes.c_int,
            ctypes.c_int,
            ctypes.POINTER(_Timespec),
            ctypes.POINTER(_Timespec),
        ]
        libc.mlockall.argtypes = [ctypes.c_int]
        return libc
    except (OSError, AttributeError):
        return None


_LIBC = _load_libc()


def monotonic_ns() -> int:
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC)


def sleep_until_ns(deadline_ns: int) -> None:
    """Sleeps until CLOCK_MONOTONIC reaches deadline_ns (absolute; immune to call latency)."""
    if _LIBC is not None:
        ts = _Timespec(deadline_ns // 1_000_000_000, deadline_ns % 1_000_000_000)
        while True:
            rc = _LIBC.clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, ctypes.byref(ts), None)
            if rc != 4:  # EINTR: a signal woke us early; go back to sleep
                return
    else:
        left = deadline_ns - monotonic_ns()
        if left > 0:
            time.sleep(left / 1e9)


@dataclass(frozen=True)
class Tick:
    index: int  # period index since the epoch (skipped periods included)
    deadline_ns: int
    woke_ns: int
    lateness_ns: int  # woke - deadline (>= 0 barring clock granularity)
    missed: int  # whole periods skipped because the previous iteration ran past them


class LatenessHistogram:
    """Log-spaced lateness bins from 1 us to 1 s (plus underflow/overflow), constant memory."""

    def __init__(self, bins_per_decade: int = 20):
        self.edges_ns = [
            int(round(1000 * 10 ** (i / bins_per_decade))) for i in range(6 * bins_per_decade + 1)
        ]
        self.counts = [0] * (len(self.edges_ns) + 1)
        self.n = 0
        self.max_ns = 0
        self.sum_ns = 0

    def add(self, lateness_ns: int) -> None:
        from bisect import bisect_right

        self.counts[bisect_right(self.edges_ns, lateness_ns)] += 1
        self.n += 1
        self.sum_ns += lateness_ns
        if lateness_ns > self.max_ns:
            self.max_ns = lateness_ns

    def quantile_ns(self, q: float) -> float:
        """Upper edge of the bin holding quantile q (a conservative estimate)."""
        if self.n == 0:
            return math.nan
        target = q * self.n
        acc = 0
        for i, c in enumerate(self.counts):
            acc += c
            if acc >= target and c:
                return float(self.edges_ns[i] if i < len(self.edges_ns) else self.max_ns)
        return float(self.max_ns)

    def summary(self) -> dict:
        return {
            'count': self.n,
            'mean_us': self.sum_ns / self.n / 1e3 if self.n else math.nan,
            'p50_us': self.quantile_ns(0.5) / 1e3,
            'p99_us': self.quantile_ns(0.99) / 1e3,
            'p999_us': self.quantile_ns(0.999) / 1e3,
            'max_us': self.max_ns / 1e3,
        }


class DeadlineLoop:
    """Absolute-deadline pacing: `tick = loop.wait_next()` once per period."""

    def __init__(self, period_ns: int, epoch_ns: int | None = None, overrun_ns: int | None = None):
        if period_ns <= 0:
            raise ValueError(f'period must be > 0 ns, got {period_ns}')
        self.period_ns = int(period_ns)
        self.epoch_ns = monotonic_ns() + self.period_ns if epoch_ns is None else int(epoch_ns)
        # A tick later than this counts as an overrun (default: a whole period).
        self.overrun_ns = self.period_ns if overrun_ns is None else int(overrun_ns)
        self.index = -1
        self.overruns = 0
        self.missed_periods = 0
        self.worst_ns, self.worst_index = 0, 0
        self.histogram = LatenessHistogram()

    def wait_next(self) -> Tick:
        nxt = self.index + 1
        now = monotonic_ns()
        deadline = self.epoch_ns + nxt * self.period_ns
        missed = 0
        if now > deadline + self.period_ns:  # already past the next one too: skip, count them
            missed = (now - deadline) // self.period_ns
            nxt += missed
            deadline = self.epoch_ns + nxt * self.period_ns
        sleep_until_ns(deadline)
        woke = monotonic_ns()
        self.index = nxt
        late = woke - deadline
        if late > self.worst_ns:  # when the worst tick was: start-up, a snapshot, a GC...
            self.worst_ns, self.worst_index = late, nxt
        self.histogram.add(max(0, late))
        if missed or late > self.overrun_ns:
            self.overruns += 1
        self.missed_periods += missed
        return Tick(nxt, deadline, woke, late, missed)

    def stats(self) -> dict:
        return dict(
            self.histogram.summary(),
            overruns=self.overruns,
            missed_periods=self.missed_periods,
            period_us=self.period_ns / 1e3,
            worst_at_s=self.worst_index * self.period_ns / 1e9,
        )


@dataclass
class OverrunPolicy:
    """What to do about late ticks: 'continue', 'hold' (keep the last command this period),
    or 'trip' (stop the trial) after `max_consecutive` overruns in a row or one overrun later than
    `trip_lateness_ns`. Overruns inside the startup grace period are counted but not acted on."""

    mode: str = 'continue'
    max_consecutive: int = 10
    trip_lateness_ns: int = 50_000_000
    grace_ns: int = 1_000_000_000
    consecutive: int = field(default=0, init=False)
    tripped_reason: str = field(default='', init=False)

    def __post_init__(self):
        if self.mode not in ('continue', 'hold', 'trip'):
            raise ValueError(f'overrun policy must be continue, hold or trip, not {self.mode!r}')

    def decide(self, tick: Tick, loop: DeadlineLoop) -> str:
        """Returns 'run', 'hold' or 'trip' for this tick."""
        overrun = tick.missed > 0 or tick.lateness_ns > loop.overrun_ns
        in_grace = tick.deadline_ns - loop.epoch_ns < self.grace_ns
        self.consecutive = self.consecutive + 1 if overrun and not in_grace else 0
        if not overrun or in_grace or self.mode == 'continue':
            return 'run'
        if self.mode == 'hold':
            return 'hold'
        if tick.lateness_ns > self.trip_lateness_ns or tick.missed * loop.period_ns > self.trip_lateness_ns:
            self.tripped_reason = (
                f'tick {tick.index} late by {tick.lateness_ns / 1e6:.3f} ms '
                f'(+{tick.missed} missed periods) > {self.trip_lateness_ns / 1e6:g} ms'
            )
            return 'trip'
        if self.consecutive >= self.max_consecutive:
            self.tripped_reason = f'{self.consecutive} consecutive overruns (limit {self.max_consecutive})'
            return 'trip'
        return 'hold'


def request_realtime(
    priority: int = 80, cpu: int | None = None, lock_memory: bool = True, freeze_gc: bool = True
) -> dict:
    """Asks for the best scheduling the host grants; returns what was obtained, never raises."""
    got: dict = {}
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        got['scheduler'] = f'SCHED_FIFO {priority}'
    except (PermissionError, OSError, AttributeError) as e:
        got['scheduler'] = f'SCHED_OTHER ({type(e).__name__}: {e})'
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
            got['affinity'] = [cpu]
        except OSError as e:
            got['affinity'] = f'unchanged ({e})'
    else:
        got['affinity'] = sorted(os.sched_getaffinity(0))
    if lock_memory:
        if _LIBC is not None and _LIBC.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
            got['mlockall'] = True
        else:
            err = ctypes.get_errno() if _LIBC is not None else 0
            got['mlockall'] = f'failed ({os.strerror(err) if err else "no libc"})'
    if freeze_gc:
        gc.collect()
        gc.freeze()
        gc.disable()
        got['gc'] = 'frozen, disabled'
    got['clock_nanosleep'] = _LIBC is not None
    return got


def release_realtime() -> None:
    """Back to normal scheduling and garbage collection (memory stays locked until exit)."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (PermissionError, OSError, AttributeError):
        pass
    gc.enable()
    gc.unfreeze()
