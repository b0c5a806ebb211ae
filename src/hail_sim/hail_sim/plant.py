"""UUV plant (``kind: uuv_vehicle``) built from a validated trial: the per-I/O-period API of
:class:`hail_sim.plant_base.PlantBase` over :mod:`hail_sim.uuv_kernel`.

Usage::

    from hail_sim.config import load_trial
    from hail_sim.vehicles import make_plant

    plant = make_plant(load_trial('uuv_lwv_3kt_12h'), 'switching')   # or 'averaged'
    out = plant.advance_io_period()                 # one I/O period (n_sub plant steps)
    out = plant.advance_io_period(10, external_pack_voltage=26.9)   # 10 periods, pack voltage given
    out['i_bat'][-1], out['v_bat'][-1], out['soc'][-1], out['speed'][-1], out['p_bat'][-1]
    snap = plant.snapshot()   # copies of all state arrays (+ step index); plant.restore(snap)

Output columns :data:`hail_sim.uuv_kernel.OUT_COLUMNS` (the common columns,
:data:`hail_sim.kernel_common.OUT_COMMON`): ``t`` [s] at the period end, ``speed``/``speed_cmd``
[m/s], ``omega_m`` [rad/s], ``torque``/``torque_cmd`` [N m], ``iq``/``id`` [A], ``p_bus`` [W] mean
motor-bus power, ``p_bat`` [W], ``i_bat`` [A] the pack current demand for the period (discharge
positive), ``v_bat`` [V] the pack voltage used (internal model or the external value), ``soc``,
``temp_c`` [C], ``p_payload`` [W], ``v_pack_model`` [V] the internal (twin) pack's terminal voltage
at that current.
"""

from __future__ import annotations

import math

import numpy as np

from . import uuv_kernel as K
from .config import LOAD_NAMES, ResolvedTrial
from .plant_base import PeriodOutputs, PlantBase, SimulationError, Snapshot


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


class Plant(PlantBase):
    """The UUV plant of a resolved trial at one fidelity (see the module docstring)."""

    kind = 'uuv_vehicle'
    kernel = K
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
        self.X[K.X_V] = v.hull.init_speed
        self.X[K.X_C] = 1.0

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


__all__ = ['Plant', 'build_parameters', 'PeriodOutputs', 'SimulationError', 'Snapshot']
