"""Causal running median (the seed's filter on the voltage readback)."""

from __future__ import annotations

import math
from bisect import bisect_left, insort
from collections import deque


class RunningMedian:
    """Median of the last ``window`` samples; O(window) per sample, about 1 us in Python.

    A window w removes bursts of up to (w-1)/2 samples and delays by about (w-1)/2 samples.
    Until the window has filled, the median of what there is. NaN samples are ignored.
    """

    def __init__(self, window: int):
        if window < 1 or window % 2 == 0:
            raise ValueError(f'median window must be a positive odd number, got {window}')
        self.window = window
        self._fifo: deque[float] = deque()
        self._sorted: list[float] = []

    def reset(self) -> None:
        self._fifo.clear()
        self._sorted.clear()

    def __len__(self) -> int:
        return len(self._fifo)

    def update(self, x: float) -> float:
        if not math.isnan(x):
            if len(self._fifo) == self.window:
                old = self._fifo.popleft()
                del self._sorted[bisect_left(self._sorted, old)]
            self._fifo.append(x)
            insort(self._sorted, x)
        return self.value

    @property
    def value(self) -> float:
        n = len(self._sorted)
        if n == 0:
            return math.nan
        if n % 2:
            return self._sorted[n // 2]
        return 0.5 * (self._sorted[n // 2 - 1] + self._sorted[n // 2])

    def get_state(self) -> list[float]:
        return list(self._fifo)

    def set_state(self, samples: list[float]) -> None:
        self.reset()
        for x in samples[-self.window:]:
            self.update(float(x))
