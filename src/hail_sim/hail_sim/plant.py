"""UUV plant built from a validated trial: the per-I/O-period API used by the CLI and the sim node.

Usage::

    from hail_sim.config import load_trial
    from hail_sim.plant import Plant

    plant = Plant(load_trial('uuv_lwv_3kt_12h'), fidelity='switching')   # or 'averaged'
    out = plant.advance_io_period()                 # one I/O period (n_sub plant steps)
    out = plant.advance_io_period(10, external_pack_voltage=26.9)   # 10 periods, pack voltage given
    out['i_bat'][-1], out['v_bat'][-1], out['soc'][-1], out['speed'][-1], out['p_bat'][-1]
    snap = plant.snapshot()   # copies of all state arrays (+ step index); plant.restore(snap)

``advance_io_period(n_periods=1, external_pack_voltage=None)`` returns a :class:`PeriodOutputs`:
one row per period, columns :data:`hail_sim.uuv_kernel.OUT_COLUMNS` (``t`` [s] at the period end,
``speed``/``speed_cmd`` [m/s], ``omega_m`` [rad/s], ``torque``/``torque_cmd`` [N m], ``iq``/``id``
[A], ``p_bus`` [W] mean motor-bus power, ``p_bat`` [W], ``i_bat`` [A] the pack current demand for
the period (discharge positive), ``v_bat`` [V] the pack voltage used (internal model or the external
value), ``soc``, ``temp_c`` [C], ``p_payload`` [W], ``v_pack_model`` [V] the internal (twin) pack's
terminal voltage at that current). The rows are views into a buffer reused by the next call: copy
what you keep. ``external_pack_voltage`` is a float (all periods) or an array (one per period); the
internal pack is still advanced with the demanded current (it is the twin). The call releases the
GIL inside the kernel.

State: ``plant.X`` (float64) and ``plant.XI`` (int64: ``XI[0]`` is the step index ``k``, t = k h).
``snapshot()``/``restore()`` round-trip them; stepping after ``restore`` is bit-identical.
Errors: :class:`SimulationError` (NaN, runaway current, pack collapse) leaves the plant at the last
good state (the start of the failing period); ``plant.status`` reports SOC stop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import uuv_kernel as K
from .battery import X_SOC, X_TEMP
from .config import LOAD_NAMES, ResolvedTrial


class PeriodOutputs:
    """Rows of per-period outputs; ``out['soc']`` gives a column (a view)."""

    __slots__ = ('data',)

    def __init__(self, data: np.ndarray):
        self.data = data

    def __getitem__(self, name: str) -> np.ndarray:
        return self.data[:, K.COL[name]]

    def __len__(self) -> int:
        return self.data.shape[0]

    def last(self) -> dict[str, float]:
        return {n: float(self.data[-1, i]) for i, n in enumerate(K.OUT_COLUMNS)}


class SimulationError(RuntimeError):
    """The plant stopped on a numerical failure; the state is the last good one."""

    def __init__(self, message: str, status: int, t: float, outputs: PeriodOutputs | None = None):
        super().__init__(message)
        self.status = status
        self.t = t
        self.outputs = outputs  # the periods completed in the failing call


@dataclass
class Snapshot:
    X: np.ndarray
    XI: np.ndarray
    fidelity: str

    @property
    def step_index(self) -> int:
        return int(self.XI[K.XI_K])


def build_parameters(rt: ResolvedTrial, fidelity: str) -> tuple[np.ndarray, int]:
    v = rt.vehicle
    m = v.machine
    d = v.drive
    h = rt.step(fidelity)
    tio_req = rt.io_period(fidelity)
    n_sub = max(1, int(round(tio_req / h)))
    P = np.zeros(K.P_SIZE)
    P[K.P_H] = h
    P[K.P_TIO] = n_sub * h
    P[K.P_RS] = m.rs
    P[K.P_LD] = m.ld
    P[K.P_LQ] = m.lq
    P[K.P_FLUX] = m.flux
    P[K.P_PP] = m.poles / 2
    P[K.P_J] = m.inertia
    P[K.P_BM] = m.bm
    P[K.P_VDC] = d.bus_voltage
    P[K.P_VMID] = d.intermediate_voltage
    P[K.P_VBD] = d.boost_device_drop
    P[K.P_RIGBT] = d.r_igbt
    P[K.P_VIGBT] = d.v_igbt
    P[K.P_TMAX] = d.torque_limit
    P[K.P_IMAX] = d.current_limit
    P[K.P_BAND] = d.hysteresis_band
    P[K.P_KP] = d.speed_kp
    P[K.P_KI] = d.speed_ki
    P[K.P_ETA] = v.propeller.efficiency
    P[K.P_GEAR] = v.propeller.gear_ratio
    P[K.P_HRCDA] = 0.5 * v.hull.rho * v.hull.c_drag * v.hull.frontal_area
    P[K.P_MASS] = v.hull.effective_mass
    P[K.P_MASSDYN] = 1.0 if v.hull.mass_dynamics else 0.0
    P[K.P_VA] = v.hull.ambient_velocity
    P[K.P_PCTRL] = v.loads.controls
    P[K.P_NSER] = v.pack.n_series
    P[K.P_MPAR] = v.pack.m_parallel
    P[K.P_AMB] = v.pack.ambient_temperature
    P[K.P_IPACKMAX] = v.pack.max_pack_current
    P[K.P_VMINCELL] = v.pack.min_cell_voltage
    P[K.P_SOCSTOP] = rt.mission.soc_stop
    eq = math.exp(-h * m.rs / m.lq)
    ed = math.exp(-h * m.rs / m.ld)
    P[K.P_EQ] = eq
    P[K.P_GQ] = (1.0 - eq) / m.rs
    P[K.P_ED] = ed
    P[K.P_GD] = (1.0 - ed) / m.rs
    P[K.P_KT] = 1.5 * (m.poles / 2) * m.flux
    P[K.P_KR] = 1.5 * (m.poles / 2) * (m.ld - m.lq)
    P[K.P_STEPINTERP] = 1.0 if rt.mission.speed_profile.interpolation == 'step' else 0.0
    P[K.P_FW] = 1.0 if d.field_weakening else 0.0
    P[K.P_VLIM] = d.voltage_utilisation * (d.bus_voltage - 2.0 * d.v_igbt) / math.sqrt(3.0)
    return P, n_sub


class Plant:
    """The UUV plant of a resolved trial at one fidelity (see the module docstring).

    ``Plant(rt)`` for an HEV trial (``vehicle.kind == 'hev_vehicle'``) returns a
    :class:`hail_sim.hev_plant.HevPlant`, which has the same API."""

    kind = 'uuv_vehicle'
    columns = K.OUT_COLUMNS
    kernel = K

    def __new__(cls, rt: ResolvedTrial, *args, **kwargs):
        if cls is Plant and getattr(rt.vehicle, 'kind', None) == 'hev_vehicle':
            from .hev_plant import HevPlant

            return super().__new__(HevPlant)
        return super().__new__(cls)

    def __init__(self, rt: ResolvedTrial, fidelity: str | None = None, buffer_periods: int = 1024):
        fidelity = fidelity or rt.fidelity
        if fidelity not in ('switching', 'averaged'):
            raise ValueError(f'unknown fidelity {fidelity!r}')
        K = self.kernel
        self.rt = rt
        self.fidelity = fidelity
        self.mode = K.MODE_SWITCHING if fidelity == 'switching' else K.MODE_AVERAGED
        self.P, self.n_sub = self.parameters(rt, fidelity)
        self.h = float(self.P[K.P_H])
        self.io_period = float(self.P[K.P_TIO])
        self.CP = rt.cell.to_array()
        self.X, self.XI = K.empty_state()
        xc = self.X[K.X_CELL : K.X_CELL + 5]
        xc[X_SOC] = rt.vehicle.pack.initial_soc
        xc[X_TEMP] = rt.vehicle.pack.initial_temperature
        self._setup(rt)
        self._bx = np.zeros_like(self.X)
        self._bxi = np.zeros_like(self.XI)
        self._buf = np.zeros((buffer_periods, K.N_OUT))
        self._ext = np.full(buffer_periods, np.nan)

    parameters = staticmethod(build_parameters)

    def _setup(self, rt: ResolvedTrial) -> None:
        """The vehicle's inputs (propeller map, speed profile, payload schedule) and the rest of
        its initial state."""
        v = rt.vehicle
        self.tw = np.asarray(v.propeller.omega, dtype=np.float64)
        self.tt = np.asarray(v.propeller.torque, dtype=np.float64)
        sp = rt.mission.speed_profile
        self.sp_t = np.asarray(sp.time, dtype=np.float64)
        self.sp_v = np.asarray(sp.speed, dtype=np.float64)
        sched = rt.mission.payload_schedule
        powers = {n: getattr(v.loads, n) for n in LOAD_NAMES}
        self.pl_t0 = np.array([s.start for s in sched], dtype=np.float64)
        self.pl_t1 = np.array([s.end for s in sched], dtype=np.float64)
        self.pl_rep = np.array([s.repeat_every or 0.0 for s in sched], dtype=np.float64)
        self.pl_p = np.array([powers[s.load] for s in sched], dtype=np.float64)
        self.X[self.kernel.X_V] = v.hull.init_speed
        self.X[self.kernel.X_C] = 1.0

    # state ---------------------------------------------------------------------------------
    @property
    def step_index(self) -> int:
        return int(self.XI[self.kernel.XI_K])

    @property
    def t(self) -> float:
        return self.step_index * self.h

    @property
    def soc(self) -> float:
        return float(self.X[self.kernel.X_CELL + X_SOC])

    @property
    def status(self) -> int:
        return int(self.XI[self.kernel.XI_STATUS])

    def snapshot(self) -> Snapshot:
        return Snapshot(self.X.copy(), self.XI.copy(), self.fidelity)

    def restore(self, snap: Snapshot) -> None:
        if snap.fidelity != self.fidelity:
            raise ValueError('snapshot is from another fidelity')
        if snap.X.shape != self.X.shape or snap.XI.shape != self.XI.shape:
            raise ValueError('snapshot is from another plant kind')
        self.X[:] = snap.X
        self.XI[:] = snap.XI

    def energies(self) -> dict[str, float]:
        X = self.X
        return {
            'battery_j': float(X[K.X_E_BAT]),
            'bus_j': float(X[K.X_E_BUS]),
            'charge_c': float(X[K.X_Q_BAT]),
            'aux_j': float(X[K.X_E_AUX]),
            'boost_loss_j': float(X[K.X_E_BOOST]),
            'copper_loss_j': float(X[K.X_E_CU]),
            'inverter_loss_j': float(X[K.X_E_INV]),
            'shaft_j': float(X[K.X_E_SHAFT]),
            'propeller_j': float(X[K.X_E_PROP]),
            'water_j': float(X[K.X_E_WATER]),
            'battery_internal_loss_j': float(X[K.X_E_BATLOSS]),
        }

    # stepping ------------------------------------------------------------------------------
    # Subclasses (the HEV plant) set their kernel module and outputs class and override
    # _setup, parameters and _run_kernel; buffer handling, input checks and failure reporting
    # stay here, once.
    outputs_class = PeriodOutputs

    def _run_kernel(self, n: int, ext: np.ndarray) -> int:
        return K.advance_periods(
            self.mode,
            self.P,
            self.CP,
            self.X,
            self.XI,
            self.tw,
            self.tt,
            self.sp_t,
            self.sp_v,
            self.pl_t0,
            self.pl_t1,
            self.pl_rep,
            self.pl_p,
            self.n_sub,
            n,
            ext,
            self._buf,
            self._bx,
            self._bxi,
        )

    def advance_io_period(self, n_periods: int = 1, external_pack_voltage=None) -> PeriodOutputs:
        kern = self.kernel
        n = int(n_periods)
        if n < 1:
            raise ValueError('n_periods must be >= 1')
        if n > self._buf.shape[0]:
            self._buf = np.zeros((n, kern.N_OUT))
            self._ext = np.full(n, np.nan)
        ext = self._ext[:n]
        if external_pack_voltage is None:
            ext[:] = np.nan
        else:
            ext[:] = external_pack_voltage
            if not np.all(np.isfinite(ext)) or np.any(ext <= 0.0):
                raise ValueError('external_pack_voltage must be finite and positive')
        self.XI[kern.XI_STATUS] = kern.ST_OK
        done = self._run_kernel(n, ext)
        st = int(self.XI[kern.XI_STATUS])
        if st not in (kern.ST_OK, kern.ST_SOC_STOP):
            raise SimulationError(
                f'{kern.STATUS_TEXT[st]} at t = {self.t:.6f} s (step {self.step_index}); '
                'the plant holds the last good state',
                st,
                self.t,
                self.outputs_class(self._buf[:done]),
            )
        return self.outputs_class(self._buf[:done])
