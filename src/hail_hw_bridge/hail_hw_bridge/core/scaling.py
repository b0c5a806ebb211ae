"""Pack scaling between the simulated n x m pack and the test pack (seed eq. 2.1, 2.2).

Seed (5 cells in series, one string): ``I_5cells* = I_pack* / m`` (2.1) and
``V_pack = n V_5cells / 5`` (2.2). Generalised to a test pack of ``n_t`` series x ``m_t``
parallel: every cell carries the same current and sees the same voltage in both packs.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class PackScaling:
    sim_series: int
    sim_parallel: int
    test_series: int = 5
    test_parallel: int = 1

    def __post_init__(self):
        for k in ('sim_series', 'sim_parallel', 'test_series', 'test_parallel'):
            v = getattr(self, k)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f'{k} must be a positive integer, got {v!r}')

    @property
    def current_ratio(self) -> float:
        """test-pack current per simulated-pack ampere (m_t / m)."""
        return self.test_parallel / self.sim_parallel

    @property
    def voltage_ratio(self) -> float:
        """simulated-pack volts per test-pack volt (n / n_t)."""
        return self.sim_series / self.test_series

    def test_current(self, sim_current_a: float) -> float:       # eq. 2.1
        return sim_current_a * self.test_parallel / self.sim_parallel

    def sim_current(self, test_current_a: float) -> float:
        return test_current_a * self.sim_parallel / self.test_parallel

    def sim_voltage(self, test_voltage_v: float) -> float:       # eq. 2.2
        return test_voltage_v * self.sim_series / self.test_series

    def test_voltage(self, sim_voltage_v: float) -> float:
        return sim_voltage_v * self.test_series / self.sim_series
