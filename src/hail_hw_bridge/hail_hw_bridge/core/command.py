"""The command path to the load: clamp (sign, magnitude, slew), supply offset, quantisation.

Whatever the sim asks, the test pack current stays in ``[min_a, max_a]`` and moves at most
``slew_a_per_s`` (a numerical fault in the seed's plant once commanded a large negative current
that over-charged the pack). The load command is the test-pack current plus the supply's current
(pack current = load current - supply current), limited to ``[0, load_upper_limit_a]`` (the
seed's 6 A, or the 60 A range), then optionally quantised to 20 mA steps (the seed's
``i_dc_load_cmd_quantization_intv``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


def quantise(value: float, quantum: float) -> float:
    if quantum <= 0:
        return value
    return round(value / quantum) * quantum


def seed_upper_limit(supply_current_a: float) -> float:
    """Appendix A: ``I_dc_cmd_upperlimit = 2*I_dc_supply``; 6 A unless that exceeds 6 A (60 A)."""
    return 60.0 if 2.0 * supply_current_a > 6.0 else 6.0


@dataclass
class ClampCounters:
    nonfinite: int = 0
    low: int = 0
    high: int = 0
    slew: int = 0
    load_range: int = 0


@dataclass
class CommandPath:
    min_a: float = 0.0                 # test-pack current (+ = discharge); < 0 charges
    max_a: float = 6.0
    slew_a_per_s: float = math.inf
    supply_offset_a: float = 0.0       # the supply's current (pack = load - supply)
    load_upper_limit_a: float = 6.0
    quantum_a: float = 0.0
    last_test_a: float = 0.0
    counters: ClampCounters = field(default_factory=ClampCounters)

    def __post_init__(self):
        if self.min_a > self.max_a:
            raise ValueError(f'min_a {self.min_a} > max_a {self.max_a}')
        if self.min_a < -self.supply_offset_a - 1e-12:
            raise ValueError(f'min_a {self.min_a} A would need more than the supply\'s '
                             f'{self.supply_offset_a} A: the load cannot source current')
        if self.max_a + self.supply_offset_a > self.load_upper_limit_a + 1e-12:
            raise ValueError(f'max_a {self.max_a} + supply {self.supply_offset_a} exceeds the load '
                             f'upper limit {self.load_upper_limit_a} A')

    def reset(self, test_a: float = 0.0) -> None:
        self.last_test_a = test_a

    def test_current(self, wanted_a: float, dt_s: float) -> float:
        """Clamped, slew-limited test-pack current for this period."""
        c = self.counters
        x = wanted_a
        if not math.isfinite(x):
            c.nonfinite += 1
            x = 0.0
        if x < self.min_a:
            c.low += 1
            x = self.min_a
        elif x > self.max_a:
            c.high += 1
            x = self.max_a
        if math.isfinite(self.slew_a_per_s):
            step = self.slew_a_per_s * max(dt_s, 0.0)
            lo, hi = self.last_test_a - step, self.last_test_a + step
            if x < lo:
                c.slew += 1
                x = lo
            elif x > hi:
                c.slew += 1
                x = hi
        self.last_test_a = x
        return x

    def load_command(self, test_a: float) -> float:
        y = test_a + self.supply_offset_a
        if y < 0.0 or y > self.load_upper_limit_a:
            self.counters.load_range += 1
            y = min(max(y, 0.0), self.load_upper_limit_a)
        return min(max(quantise(y, self.quantum_a), 0.0), self.load_upper_limit_a)

    def get_state(self) -> dict:
        return {'last_test_a': self.last_test_a, 'counters': vars(self.counters).copy()}

    def set_state(self, st: dict) -> None:
        self.last_test_a = float(st['last_test_a'])
        if 'counters' in st:
            self.counters = ClampCounters(**{k: int(v) for k, v in st['counters'].items()})
