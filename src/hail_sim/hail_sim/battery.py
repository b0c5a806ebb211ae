"""Lithium-ion cell and pack model (docs/models.md section 1).

One implementation of the cell equations, as numba functions that the plant kernels call directly,
plus a thin Python wrapper (:class:`PackModel`) for callers that step a pack from Python (the bench
emulator, tests). Sign convention: current positive when discharging. SI units, temperature in C.

Cell (Chen & Rincon-Mora 2006 structure)::

    SOC[k+1] = SOC[k] - h I / (Q f_rate f_T f_cycle)  [- SOC[k] (1 - exp(-h / (R_sd Q)))]
    V_x[k+1] = V_x[k] exp(-h/tau_x) + R_x (1 - exp(-h/tau_x)) I      x in {TS, TL}, tau_x = R_x C_x
    V_cell   = Voc(SOC) - I R_s(SOC) - V_TS - V_TL

The RC update is the exact zero-order-hold solution for a current held over the step (stable for any
h); R and C are evaluated at the SOC at the start of the step. Lumped thermal model per cell, also an
exact ZOH update::

    C_th dT/dt = P_loss - (T - T_amb) / R_th,   P_loss = I^2 R_s + V_TS^2/R_TS + V_TL^2/R_TL

Pack: n cells in series, m strings in parallel, all cells identical; each cell carries I_pack/m and
V_pack = n V_cell.

Parameter array layout (float64, see :data:`P_SIZE`): six SOC functions of the form
``a exp(b s) + c + d s + e s^2 + f s^3`` (6 coefficients each, order voc, r_s, r_ts, c_ts, r_tl,
c_tl), then capacity [C], the capacity-factor hooks, the thermal constants and the self-discharge
conductance [S] (0: none).
Cell state array (:data:`X_SIZE`): soc, v_ts [V], v_tl [V], temperature [C], charge out [C].
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import yaml
from numba import njit
from pydantic import BaseModel, ConfigDict, Field, field_validator

from hail_msgs_py.configio import resolve_config
from hail_msgs_py.limits import CellRatings

FUNC_NAMES = ('voc', 'r_s', 'r_ts', 'c_ts', 'r_tl', 'c_tl')
F_VOC, F_RS, F_RTS, F_CTS, F_RTL, F_CTL = range(6)
P_Q = 36
P_RATE = 37
P_TEMP = 38
P_CYCLE = 39
P_CYCLES = 40
P_CTH = 41
P_RTH = 42
P_GSD = 43
P_SIZE = 44

X_SOC, X_VTS, X_VTL, X_TEMP, X_QOUT = range(5)
X_SIZE = 5

T_REF_C = 25.0


# ---------------------------------------------------------------------------------------------
# numba kernels (the only implementation of the cell equations)
# ---------------------------------------------------------------------------------------------


# Chen's C_TS and C_TL fits turn negative below SOC ~0.02: the R and C functions are held at their
# SOC_RC_FLOOR values below it (Voc uses the whole [0, 1] range).
SOC_RC_FLOOR = 0.05


@njit(cache=True, nogil=True, inline='always')
def soc_function(p, k, soc):
    """Evaluate SOC function ``k`` (0..5) of parameter array ``p`` at ``soc``, clamped to [0, 1]
    for Voc and to [SOC_RC_FLOOR, 1] for the R and C functions."""
    s = min(max(soc, 0.0 if k == 0 else SOC_RC_FLOOR), 1.0)
    b = 6 * k
    return p[b] * math.exp(p[b + 1] * s) + p[b + 2] + s * (p[b + 3] + s * (p[b + 4] + s * p[b + 5]))


@njit(cache=True, nogil=True)
def cell_ocv(p, x):
    """Open-circuit voltage of a cell in state ``x``."""
    return soc_function(p, F_VOC, x[X_SOC])


@njit(cache=True, nogil=True)
def cell_voltage(p, x, i_cell):
    """Terminal voltage of a cell in state ``x`` carrying ``i_cell`` (A, discharge positive)."""
    s = x[X_SOC]
    return soc_function(p, F_VOC, s) - i_cell * soc_function(p, F_RS, s) - x[X_VTS] - x[X_VTL]


@njit(cache=True, nogil=True)
def cell_thevenin(p, x):
    """(E, R): the cell is E - R*I for a current held over a short time (E = Voc - V_TS - V_TL)."""
    s = x[X_SOC]
    return soc_function(p, F_VOC, s) - x[X_VTS] - x[X_VTL], soc_function(p, F_RS, s)


@njit(cache=True, nogil=True)
def capacity_factor(p, x, i_cell):
    """f_rate * f_T * f_cycle (hooks; all 1 with zero coefficients), floored at 0.05."""
    i_1c = p[P_Q] / 3600.0
    f_rate = 1.0 - p[P_RATE] * abs(i_cell) / i_1c
    f_t = 1.0 + p[P_TEMP] * (x[X_TEMP] - T_REF_C)
    f_cyc = 1.0 - p[P_CYCLE] * p[P_CYCLES]
    f = f_rate * f_t * f_cyc
    return max(f, 0.05)


@njit(cache=True, nogil=True)
def cell_advance(p, x, i_cell, dt, ambient_c):
    """Advance cell state ``x`` in place by ``dt`` seconds at constant ``i_cell`` (exact ZOH)."""
    s = x[X_SOC]
    rs = soc_function(p, F_RS, s)
    rts = soc_function(p, F_RTS, s)
    cts = soc_function(p, F_CTS, s)
    rtl = soc_function(p, F_RTL, s)
    ctl = soc_function(p, F_CTL, s)
    vts = x[X_VTS]
    vtl = x[X_VTL]
    # heat over the step from the state at its start
    p_loss = i_cell * i_cell * rs + vts * vts / rts + vtl * vtl / rtl
    ets = math.exp(-dt / (rts * cts))
    etl = math.exp(-dt / (rtl * ctl))
    x[X_VTS] = vts * ets + rts * (1.0 - ets) * i_cell
    x[X_VTL] = vtl * etl + rtl * (1.0 - etl) * i_cell
    x[X_SOC] = s - dt * i_cell / (p[P_Q] * capacity_factor(p, x, i_cell))
    g_sd = p[P_GSD]
    if g_sd != 0.0:
        # Chen & Rincon-Mora's self-discharge resistor across the SOC capacitor (1 V = SOC 1):
        # an internal current SOC/R_sd that leaves the terminals' charge (X_QOUT) alone. Exact for
        # the drain alone, s exp(-dt/(R_sd Q)); 0 (R_sd infinite) skips it, bit for bit.
        x[X_SOC] -= s * (1.0 - math.exp(-dt * g_sd / p[P_Q]))
    x[X_QOUT] += i_cell * dt
    r_th = p[P_RTH]
    t_inf = ambient_c + p_loss * r_th
    x[X_TEMP] = t_inf + (x[X_TEMP] - t_inf) * math.exp(-dt / (r_th * p[P_CTH]))


@njit(cache=True, nogil=True)
def cell_current_for_power(p, x, p_cell, v_min):
    """Current a cell must carry to deliver ``p_cell`` watts at its terminals now.

    Solves ``(E - R I) I = P``; returns the smaller root. When ``P`` exceeds the maximum power
    ``E^2 / 4R`` (or the terminal voltage would fall below ``v_min``) the current that holds
    the terminal at ``max(v_min, E/2)`` is returned instead (the caller sees a voltage collapse).
    """
    e, r = cell_thevenin(p, x)
    disc = e * e - 4.0 * r * p_cell
    if disc <= 0.0:
        return e / (2.0 * r)
    i = 2.0 * p_cell / (e + math.sqrt(disc))
    if e - r * i < v_min:
        i = (e - v_min) / r if e > v_min else 0.0
    return i


@njit(cache=True, nogil=True)
def pack_advance_many(p, x, i_pack, dt, n_steps, m_parallel, ambient_c):
    """Advance a pack ``n_steps`` times at a constant pack current (for bulk use)."""
    i_cell = i_pack / m_parallel
    for _ in range(n_steps):
        cell_advance(p, x, i_cell, dt, ambient_c)


# ---------------------------------------------------------------------------------------------
# parameter sets (data)
# ---------------------------------------------------------------------------------------------


class CellParameters(BaseModel):
    """A cell parameter set (config/packs/<name>.yaml, ``kind: cell``)."""

    model_config = ConfigDict(extra='forbid', frozen=True)

    kind: str = Field(pattern='^cell$')
    name: str
    capacity_c: float = Field(gt=0.0, description='charge per cell [C]')
    functions: dict[str, list[float]]
    rate_coeff: float = Field(0.0, ge=0.0, lt=1.0)
    temp_coeff_per_k: float = Field(0.0, ge=-0.05, le=0.05)
    cycle_coeff: float = Field(0.0, ge=0.0, lt=1.0)
    cycles: float = Field(0.0, ge=0.0)
    heat_capacity_j_per_k: float = Field(45.0, gt=0.0)
    thermal_resistance_k_per_w: float = Field(15.0, gt=0.0)
    self_discharge_resistance_ohm: float | None = Field(
        None, gt=0.0, description='Chen & Rincon-Mora R_self-discharge across the SOC capacitor '
        '(current SOC/R per cell, SOC as volts); None: no self-discharge')
    ratings: CellRatings = Field(description="the datasheet's hard bounds that no limit may exceed")
    mass_kg: float | None = Field(None, gt=0.0, description="the cell's mass (a design sweep's pack "
                                  'mass: n_series x m_parallel of it); None: not known')

    @field_validator('functions')
    @classmethod
    def _check_functions(cls, v: dict[str, list[float]]) -> dict[str, list[float]]:
        missing = [k for k in FUNC_NAMES if k not in v]
        unknown = [k for k in v if k not in FUNC_NAMES]
        if missing or unknown:
            raise ValueError(f'functions: missing {missing}, unknown {unknown}; need {list(FUNC_NAMES)}')
        for k, c in v.items():
            if len(c) != 6 or not all(math.isfinite(float(a)) for a in c):
                raise ValueError(f'functions.{k}: need 6 finite coefficients [a, b, c, d, e, f]')
        # every R and C must be positive over the SOC range
        s = np.linspace(SOC_RC_FLOOR, 1.0, 201)
        for k in FUNC_NAMES[1:]:
            a, b, c, d, e, f = v[k]
            val = a * np.exp(b * s) + c + d * s + e * s**2 + f * s**3
            if np.any(val <= 0.0):
                raise ValueError(f'functions.{k}: must be positive for SOC in [{SOC_RC_FLOOR}, 1]')
        return v

    def to_array(self) -> np.ndarray:
        p = np.zeros(P_SIZE)
        for k, name in enumerate(FUNC_NAMES):
            p[6 * k : 6 * k + 6] = self.functions[name]
        p[P_Q] = self.capacity_c
        p[P_RATE] = self.rate_coeff
        p[P_TEMP] = self.temp_coeff_per_k
        p[P_CYCLE] = self.cycle_coeff
        p[P_CYCLES] = self.cycles
        p[P_CTH] = self.heat_capacity_j_per_k
        p[P_RTH] = self.thermal_resistance_k_per_w
        r_sd = self.self_discharge_resistance_ohm
        p[P_GSD] = 0.0 if r_sd is None else 1.0 / r_sd
        return p

    def ocv(self, soc: float) -> float:
        x = np.zeros(X_SIZE)
        x[X_SOC] = soc
        return float(cell_ocv(self.to_array(), x))

    def soc_at_ocv(self, voltage_v: float) -> float:
        """The SOC in [0, 1] at which this cell's open-circuit voltage reads ``voltage_v`` (how a
        lab puts a model at a rested cell); ValueError outside ocv(0)..ocv(1) or where the OCV is
        not monotonic there."""
        from scipy.optimize import brentq
        lo, hi = self.ocv(0.0), self.ocv(1.0)
        if not lo <= voltage_v <= hi:
            raise ValueError(f'{voltage_v:.4f} V a cell is outside cell {self.name}\'s open-circuit '
                             f'range {lo:.4f} V (SOC 0) .. {hi:.4f} V (SOC 1)')
        grid = np.linspace(0.0, 1.0, 201)
        if np.any(np.diff([self.ocv(s) for s in grid]) <= 0.0):
            raise ValueError(f'cell {self.name}: its open-circuit voltage is not monotonic in SOC: '
                             'no single SOC reads a voltage')
        return float(brentq(lambda s: self.ocv(s) - voltage_v, 0.0, 1.0, xtol=1e-9))


def load_cell_parameters(name_or_path: str | Path) -> CellParameters:
    """Load a cell parameter set: ``"cgr18650a"``, ``"chen2006"`` or a YAML path."""
    path = resolve_config(name_or_path, 'packs')
    with open(path) as fh:
        data = yaml.safe_load(fh)
    return CellParameters.model_validate(data)


# ---------------------------------------------------------------------------------------------
# Python-level pack
# ---------------------------------------------------------------------------------------------


class ThermalSettings(BaseModel):
    """Optional override of the cell's lumped thermal constants."""

    model_config = ConfigDict(extra='forbid')
    heat_capacity_j_per_k: float = Field(gt=0.0)
    thermal_resistance_k_per_w: float = Field(gt=0.0)


class PackModel:
    """n series x m parallel pack of identical cells, stepped from Python.

    ``advance(current_a, dt_s)`` holds the pack current (discharge positive) over ``dt_s`` and
    updates the state with the exact ZOH solution; ``terminal_voltage(current_a)`` is the pack
    voltage under that current at the present state. ``get_state()`` returns a copy of the state
    array; ``set_state`` restores it, after which stepping continues bit-identically.
    """

    def __init__(
        self,
        cell: CellParameters | str | Path,
        n_series: int,
        m_parallel: int,
        soc: float = 0.85,
        temperature_c: float = 25.0,
        ambient_c: float = 25.0,
        thermal: ThermalSettings | dict | None = None,
    ) -> None:
        if not isinstance(cell, CellParameters):
            cell = load_cell_parameters(cell)
        if int(n_series) < 1 or int(m_parallel) < 1:
            raise ValueError('n_series and m_parallel must be >= 1')
        if not 0.0 <= soc <= 1.0:
            raise ValueError('soc must be in [0, 1]')
        self.cell = cell
        self.n_series = int(n_series)
        self.m_parallel = int(m_parallel)
        self.ambient_c = float(ambient_c)
        self.params = cell.to_array()
        if thermal is not None:
            th = thermal if isinstance(thermal, ThermalSettings) else ThermalSettings(**thermal)
            self.params[P_CTH] = th.heat_capacity_j_per_k
            self.params[P_RTH] = th.thermal_resistance_k_per_w
        self._x = np.zeros(X_SIZE)
        self._x[X_SOC] = soc
        self._x[X_TEMP] = temperature_c

    # state ---------------------------------------------------------------------------------
    def get_state(self) -> np.ndarray:
        return self._x.copy()

    def set_state(self, state: np.ndarray) -> None:
        state = np.asarray(state, dtype=np.float64)
        if state.shape != (X_SIZE,):
            raise ValueError(f'state must have shape ({X_SIZE},)')
        self._x[:] = state

    @property
    def soc(self) -> float:
        return float(self._x[X_SOC])

    @property
    def temperature_c(self) -> float:
        return float(self._x[X_TEMP])

    @property
    def charge_out_c(self) -> float:
        """Charge delivered by the pack since construction [C] (pack level)."""
        return float(self._x[X_QOUT]) * self.m_parallel

    # behaviour -----------------------------------------------------------------------------
    def open_circuit_voltage(self) -> float:
        return self.n_series * float(cell_ocv(self.params, self._x))

    def cell_voltage(self, current_a: float) -> float:
        """Voltage of one cell when the pack carries ``current_a``."""
        return float(cell_voltage(self.params, self._x, current_a / self.m_parallel))

    def terminal_voltage(self, current_a: float) -> float:
        return self.n_series * self.cell_voltage(current_a)

    def warm(self) -> None:
        """Compile (or load from cache) every kernel the pack steps with, state unchanged: the
        emulator's first period must not wait for a compile."""
        x = self.get_state()
        self.advance(0.0, 1e-6)
        self.terminal_voltage(0.0)
        self.open_circuit_voltage()
        self.set_state(x)

    def advance(self, current_a: float, dt_s: float) -> None:
        if not dt_s > 0.0:
            raise ValueError('dt_s must be > 0')
        cell_advance(self.params, self._x, float(current_a) / self.m_parallel, float(dt_s), self.ambient_c)

    def current_for_power(self, power_w: float, v_min_cell: float = 0.0) -> float:
        """Pack current that delivers ``power_w`` at the terminals at the present state."""
        i_cell = cell_current_for_power(
            self.params, self._x, power_w / (self.n_series * self.m_parallel), v_min_cell
        )
        return float(i_cell) * self.m_parallel
