"""Drive cycles (speed schedules) for the HEV plant.

``udds``, ``hwfet`` and ``us06`` are read from the package's ``config/cycles/<name>.csv`` (EPA
schedules at 1 Hz, taken unchanged from fastsim 2.1.5, Apache-2.0: see ``config/cycles/NOTICE-fastsim``
and ``LICENSE-fastsim``). ``ftp75`` is built here: UDDS, a 600 s soak at rest, then UDDS 0-505 s
(the hot-start phase), 2474 s in all. A path to any CSV with the same columns (``cycSecs``,
``cycMps``, optionally ``cycGrade``) is accepted too.

A :class:`Cycle` holds time [s] (strictly increasing, from 0), speed [m/s] and grade (rise over
run, a fraction) at each point; the plant interpolates linearly between points.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hail_msgs_py.configio import builtin_config_dir

BUILTIN_CSV = ('udds', 'hwfet', 'us06')
BUILTIN = BUILTIN_CSV + ('ftp75',)
FTP75_SOAK_S = 600.0
FTP75_HOT_END_S = 505.0


@dataclass(frozen=True)
class Cycle:
    name: str
    time: np.ndarray
    speed: np.ndarray
    grade: np.ndarray

    @property
    def duration(self) -> float:
        return float(self.time[-1])

    @property
    def distance_m(self) -> float:
        """Distance of the schedule (trapezoidal, as the linear interpolation the plant follows)."""
        return float(np.trapezoid(self.speed, self.time))

    @property
    def max_speed(self) -> float:
        return float(np.max(self.speed))

    def repeated(self, n: int) -> Cycle:
        """The cycle back to back ``n`` times (the joins share their rest point)."""
        if n == 1:
            return self
        ts, vs, gs = [self.time], [self.speed], [self.grade]
        for k in range(1, n):
            ts.append(self.time[1:] + k * self.duration)
            vs.append(self.speed[1:])
            gs.append(self.grade[1:])
        return Cycle(f'{self.name}x{n}', np.concatenate(ts), np.concatenate(vs), np.concatenate(gs))


def read_cycle_csv(path: str | Path, name: str | None = None) -> Cycle:
    path = Path(path)
    with open(path, newline='') as fh:
        rows = list(csv.DictReader(fh))
    if not rows or 'cycSecs' not in rows[0] or 'cycMps' not in rows[0]:
        raise ValueError(f'{path}: need columns cycSecs and cycMps')
    t = np.array([float(r['cycSecs']) for r in rows])
    v = np.array([float(r['cycMps']) for r in rows])
    g = np.array([float(r.get('cycGrade') or 0.0) for r in rows])
    if t[0] != 0.0 or np.any(np.diff(t) <= 0.0):
        raise ValueError(f'{path}: cycSecs must start at 0 and increase strictly')
    if not (np.all(np.isfinite(v)) and np.all(v >= 0.0) and np.all(v < 70.0)):
        raise ValueError(f'{path}: cycMps must be finite, in [0, 70) m/s')
    if not (np.all(np.isfinite(g)) and np.all(np.abs(g) < 0.5)):
        raise ValueError(f'{path}: cycGrade must be a fraction below 0.5 in magnitude')
    return Cycle(name or path.stem, t, v, g)


def ftp75() -> Cycle:
    """FTP-75: UDDS (cold start, 0-1369 s), 600 s soak, UDDS 0-505 s again (hot start)."""
    u = load_cycle('udds')
    t_soak_end = u.duration + FTP75_SOAK_S
    hot = u.time <= FTP75_HOT_END_S
    t = np.concatenate([u.time, [t_soak_end], t_soak_end + u.time[hot][1:]])
    v = np.concatenate([u.speed, [0.0], u.speed[hot][1:]])
    g = np.concatenate([u.grade, [0.0], u.grade[hot][1:]])
    return Cycle('ftp75', t, v, g)


def load_cycle(name_or_path: str | Path) -> Cycle:
    """A built-in cycle by name (``udds``, ``hwfet``, ``us06``, ``ftp75``) or a CSV path."""
    key = str(name_or_path).lower()
    if key == 'ftp75':
        return ftp75()
    if key in BUILTIN_CSV:
        return read_cycle_csv(builtin_config_dir('cycles') / f'{key}.csv', key)
    p = Path(name_or_path)
    if p.suffix == '.csv' and p.exists():
        return read_cycle_csv(p)
    builtin = ', '.join(BUILTIN)
    raise FileNotFoundError(f'no drive cycle {name_or_path!r} (built-in: {builtin}, or a CSV path)')


__all__ = ['Cycle', 'load_cycle', 'read_cycle_csv', 'ftp75', 'BUILTIN']
