"""Software protection: LM35 thermal trip, two-tier voltage limits, plausibility, watchdog.

All plain state machines fed one sample at a time; each trip is latched until reset and carries a
reason that names the value and the limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


def lm35_celsius(volts: float, volts_per_c: float = 0.010, offset_c: float = 0.0) -> float:
    return volts / volts_per_c + offset_c


@dataclass
class Debounced:
    """True after ``count`` consecutive True samples."""

    count: int
    run: int = 0

    def update(self, cond: bool) -> bool:
        self.run = self.run + 1 if cond else 0
        return self.run >= self.count


class ThermalTrip:
    """45 C trip (debounced against ADC spikes) with a warning level below it."""

    def __init__(self, trip_c: float = 45.0, warn_c: float = 40.0, debounce: int = 3):
        if warn_c > trip_c:
            raise ValueError('warn_c must not exceed trip_c')
        self.trip_c, self.warn_c = trip_c, warn_c
        self._trip = Debounced(debounce)
        self._warn = Debounced(debounce)
        self.tripped = False
        self.warning = False
        self.reason = ''
        self.last_c = math.nan

    def update(self, temp_c: float) -> bool:
        """Returns True on the sample that trips."""
        self.last_c = temp_c
        hot = not (temp_c < self.trip_c)          # NaN counts as hot: a dead sensor trips
        self.warning = self._warn.update(not (temp_c < self.warn_c))
        if not self.tripped and self._trip.update(hot):
            self.tripped = True
            self.reason = (f'test-pack temperature {temp_c:.2f} C at or above the '
                           f'{self.trip_c:g} C trip for {self._trip.count} samples')
            return True
        return False

    def reset(self) -> None:
        self.tripped = False
        self.reason = ''
        self._trip.run = self._warn.run = 0

    def get_state(self) -> dict:
        return {'trip_run': self._trip.run, 'warn_run': self._warn.run, 'tripped': self.tripped,
                'warning': self.warning, 'reason': self.reason, 'last_c': self.last_c}

    def set_state(self, st: dict) -> None:
        self._trip.run, self._warn.run = int(st['trip_run']), int(st['warn_run'])
        self.tripped, self.warning = bool(st['tripped']), bool(st['warning'])
        self.reason, self.last_c = str(st['reason']), float(st['last_c'])


@dataclass
class VoltageLimits:
    """Two tiers on the unfiltered test-pack voltage: warning, then fault (debounced)."""

    fault_low_v: float = 15.0
    warn_low_v: float = 15.5
    warn_high_v: float = 20.8
    fault_high_v: float = 21.0
    debounce: int = 5

    def __post_init__(self):
        if not (self.fault_low_v <= self.warn_low_v < self.warn_high_v <= self.fault_high_v):
            raise ValueError('voltage limits must satisfy fault_low <= warn_low < warn_high '
                             '<= fault_high')
        self._hi = Debounced(self.debounce)
        self._lo = Debounced(self.debounce)
        self.warning = ''

    def update(self, v: float) -> tuple[str, str]:
        """Returns ('', '') or (kind, reason) with kind 'over' / 'under' when a fault trips."""
        if self._hi.update(not (v <= self.fault_high_v)):
            return 'over', (f'test-pack voltage {v:.3f} V above the {self.fault_high_v:g} V limit '
                            f'for {self.debounce} samples')
        if self._lo.update(not (v >= self.fault_low_v)):
            return 'under', (f'test-pack voltage {v:.3f} V below the {self.fault_low_v:g} V limit '
                             f'for {self.debounce} samples')
        self.warning = ('high' if v > self.warn_high_v else 'low' if v < self.warn_low_v else '')
        return '', ''

    def get_state(self) -> dict:
        return {'hi_run': self._hi.run, 'lo_run': self._lo.run, 'warning': self.warning}

    def set_state(self, st: dict) -> None:
        self._hi.run, self._lo.run = int(st['hi_run']), int(st['lo_run'])
        self.warning = str(st['warning'])


class Plausibility:
    """Readback current within the command error budget; readings that stop changing."""

    def __init__(self, gain_tol: float = 0.045, abs_tol_a: float = 0.05, debounce: int = 50,
                 stuck_periods: int = 200, stuck_min_change_a: float = 0.05):
        self.gain_tol, self.abs_tol_a = gain_tol, abs_tol_a
        self._bad = Debounced(debounce)
        self.stuck_periods = stuck_periods
        self.stuck_min_change_a = stuck_min_change_a
        self._same = 0
        self._last: tuple[float, float] | None = None
        self._cmd_lo = math.inf
        self._cmd_hi = -math.inf

    def update(self, cmd_a: float, v: float, i: float) -> str:
        """Returns '' or the reason of a plausibility fault."""
        if not math.isnan(i):
            tol = self.gain_tol * abs(cmd_a) + self.abs_tol_a
            if self._bad.update(abs(i - cmd_a) > tol):
                return (f'load current readback {i:.4f} A differs from the command {cmd_a:.4f} A '
                        f'by more than {tol:.4f} A for {self._bad.count} periods')
        if self.stuck_periods > 0:
            pair = (v, i)
            if self._last is not None and (pair == self._last or
                                           (math.isnan(i) and v == self._last[0])):
                self._same += 1
                self._cmd_lo = min(self._cmd_lo, cmd_a)
                self._cmd_hi = max(self._cmd_hi, cmd_a)
                if (self._same >= self.stuck_periods
                        and self._cmd_hi - self._cmd_lo >= self.stuck_min_change_a):
                    return (f'readings stuck at {v:.4f} V / {i:.4f} A for {self._same} periods '
                            f'while the command moved {self._cmd_hi - self._cmd_lo:.3f} A')
            else:
                self._same = 0
                self._cmd_lo, self._cmd_hi = cmd_a, cmd_a
            self._last = pair
        return ''

    def reset(self) -> None:
        self._bad.run = 0
        self._same = 0
        self._last = None

    def get_state(self) -> dict:
        return {'bad_run': self._bad.run, 'same': self._same,
                'last': None if self._last is None else list(self._last),
                'cmd_lo': self._cmd_lo, 'cmd_hi': self._cmd_hi}

    def set_state(self, st: dict) -> None:
        self._bad.run, self._same = int(st['bad_run']), int(st['same'])
        self._last = None if st['last'] is None else (float(st['last'][0]), float(st['last'][1]))
        self._cmd_lo, self._cmd_hi = float(st['cmd_lo']), float(st['cmd_hi'])


class CommandWatchdog:
    """No fresh command within ``periods`` I/O periods -> expired (latched until fed and reset)."""

    def __init__(self, periods: int, period_ns: int):
        if periods < 1 or period_ns < 1:
            raise ValueError('watchdog periods and period_ns must be >= 1')
        self.periods = periods
        self.period_ns = period_ns
        self.timeout_ns = periods * period_ns
        self.last_ns: int | None = None
        self.expired = False

    def feed(self, now_ns: int) -> None:
        self.last_ns = now_ns

    def arm(self, now_ns: int) -> None:
        self.last_ns = now_ns
        self.expired = False

    def check(self, now_ns: int) -> bool:
        """True on the check that expires it."""
        if self.expired or self.last_ns is None:
            return False
        if now_ns - self.last_ns > self.timeout_ns:
            self.expired = True
            return True
        return False

    def age_periods(self, now_ns: int) -> float:
        return math.nan if self.last_ns is None else (now_ns - self.last_ns) / self.period_ns
