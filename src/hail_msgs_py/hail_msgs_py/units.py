"""Quantities with units in configuration files.

A dimensional value in a config file is written as a string ``"<number> <unit>"`` (``"11 us"``,
``"11.4 mH"``, ``"3 kn"``). The value is converted to SI; a unit of the wrong kind (``"3 V"`` where a
time is expected), a bare number where a unit is required, or an unknown unit is rejected, and the
pydantic error names the key. Lists of values are written as ``{unit: rad/s, values: [...]}``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Annotated, Any

from pydantic import BeforeValidator, ValidationInfo

# unit string -> (SI dimension, factor to SI)
_UNITS: dict[str, tuple[str, float]] = {
    's': ('s', 1.0),
    'ms': ('s', 1e-3),
    'us': ('s', 1e-6),
    'ns': ('s', 1e-9),
    'min': ('s', 60.0),
    'h': ('s', 3600.0),
    'V': ('V', 1.0),
    'mV': ('V', 1e-3),
    'kV': ('V', 1e3),
    'A': ('A', 1.0),
    'mA': ('A', 1e-3),
    'W': ('W', 1.0),
    'mW': ('W', 1e-3),
    'kW': ('W', 1e3),
    'ohm': ('ohm', 1.0),
    'mohm': ('ohm', 1e-3),
    'kohm': ('ohm', 1e3),
    'H': ('H', 1.0),
    'mH': ('H', 1e-3),
    'uH': ('H', 1e-6),
    'Wb': ('Wb', 1.0),
    'F': ('F', 1.0),
    'mF': ('F', 1e-3),
    'uF': ('F', 1e-6),
    'C': ('C', 1.0),
    'Ah': ('C', 3600.0),
    'mAh': ('C', 3.6),
    'J': ('J', 1.0),
    'Wh': ('J', 3600.0),
    'kWh': ('J', 3.6e6),
    'kg': ('kg', 1.0),
    'g': ('kg', 1e-3),
    'm': ('m', 1.0),
    'cm': ('m', 1e-2),
    'mm': ('m', 1e-3),
    'm^2': ('m^2', 1.0),
    'cm^2': ('m^2', 1e-4),
    'kg*m^2': ('kg*m^2', 1.0),
    'N*m': ('N*m', 1.0),
    'N*m*s': ('N*m*s', 1.0),
    'rad/s': ('rad/s', 1.0),
    'rpm': ('rad/s', 2.0 * math.pi / 60.0),
    'm/s': ('m/s', 1.0),
    'kn': ('m/s', 1852.0 / 3600.0),
    'm/s^2': ('m/s^2', 1.0),
    'kg/m^3': ('kg/m^3', 1.0),
    'degC': ('degC', 1.0),
    'K/W': ('K/W', 1.0),
    'J/K': ('J/K', 1.0),
}

_QTY = re.compile(r'^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*([A-Za-z^*/0-9]+)\s*$')


def to_si(value: Any, dim: str) -> float:
    """Convert ``"<number> <unit>"`` to SI, checking that the unit has dimension ``dim``."""
    if isinstance(value, bool) or isinstance(value, (int, float)):
        raise ValueError(f"needs a unit of {dim} (write e.g. '{value} {dim}')")
    if not isinstance(value, str):
        raise ValueError(f"expected '<number> <unit>' with a unit of {dim}, got {value!r}")
    m = _QTY.match(value)
    if not m:
        raise ValueError(f"cannot read {value!r} as '<number> <unit>'")
    num, unit = float(m.group(1)), m.group(2)
    if unit not in _UNITS:
        raise ValueError(f'unknown unit {unit!r} in {value!r}')
    udim, factor = _UNITS[unit]
    if udim != dim:
        raise ValueError(f'wrong unit {unit!r} ({udim}) in {value!r}: expected a unit of {dim}')
    out = num * factor
    if not math.isfinite(out):
        raise ValueError(f'{value!r} is not finite')
    return out


def list_to_si(value: Any, dim: str) -> list[float]:
    """``{unit: <unit>, values: [...]}`` -> list of SI floats."""
    if not isinstance(value, dict) or set(value) != {'unit', 'values'}:
        raise ValueError(f'expected {{unit: <unit of {dim}>, values: [...]}}')
    unit = value['unit']
    vals = value['values']
    if not isinstance(vals, list) or not vals:
        raise ValueError('values must be a non-empty list')
    out = []
    for v in vals:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ValueError(f'values must be numbers, got {v!r}')
        out.append(to_si(f'{float(v)!r} {unit}', dim))
    return out


@dataclass(frozen=True)
class SIUnit:
    """Marks a field as a quantity: the SI unit its value is held in."""

    unit: str


def unit_of(field) -> str:
    """The SI unit of a pydantic field declared with :func:`Q` or :func:`QList` ('' if none)."""
    return next((m.unit for m in field.metadata if isinstance(m, SIUnit)), '')


def _resolved(info: ValidationInfo) -> bool:
    """Validating a resolved configuration (the run manifest): values are already SI numbers."""
    return bool(info.context and info.context.get('si'))


def Q(dim: str):  # noqa: N802 - reads like a type
    """Annotated float type: a quantity of dimension ``dim`` converted to SI. A resolved
    configuration (validation context ``{'si': True}``) holds SI numbers: taken as they are."""
    def check(v, info: ValidationInfo, _d=dim):
        if _resolved(info) and isinstance(v, (int, float)) and not isinstance(v, bool):
            return float(v)
        return to_si(v, _d)
    return Annotated[float, BeforeValidator(check), SIUnit(dim)]


def QList(dim: str):  # noqa: N802
    """Annotated list type: ``{unit, values}`` converted to a list of SI floats (SI numbers as
    they are in a resolved configuration)."""
    def check(v, info: ValidationInfo, _d=dim):
        if _resolved(info) and isinstance(v, list):
            return [float(x) for x in v]
        return list_to_si(v, _d)
    return Annotated[list[float], BeforeValidator(check), SIUnit(dim)]


def exact_ns(seconds: float, what: str) -> int:
    """``seconds`` as a whole number of nanoseconds (sim time is ``k * h`` in exact integer ns), or
    a ValueError naming ``what``. One function for the sim loop and the run manifest's timing."""
    ns = round(seconds * 1e9)
    if ns <= 0 or abs(ns - seconds * 1e9) > 1e-3:
        raise ValueError(f'{what} = {seconds!r} s is not a whole number of nanoseconds')
    return int(ns)
