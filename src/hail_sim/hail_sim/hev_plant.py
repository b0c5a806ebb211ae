"""HEV plant built from a validated trial (``kind: hev_vehicle``): the per-I/O-period API of
:class:`hail_sim.plant_base.PlantBase` over :mod:`hail_sim.hev_kernel` (build it with
:func:`hail_sim.vehicles.make_plant`).

``advance_io_period(n_periods=1, external_pack_voltage=None)`` returns a
:class:`~hail_sim.plant_base.PeriodOutputs`: ``out[name]`` reads any column of
:data:`hail_sim.hev_kernel.OUT_COLUMNS`; ``out.data`` holds the first
:data:`~hail_sim.hev_kernel.N_COMMON` columns, which are the UUV plant's columns in the UUV order
(``t, speed, speed_cmd, omega_m, torque, iq, id, p_bus, p_bat, i_bat, v_bat, soc, temp_c, p_payload,
v_pack_model, torque_cmd``; here ``iq``/``id`` are the field-frame stator currents and ``p_payload``
the accessory load), ``out.full`` all columns (adds ``gear`` (1-based),
``lambda_r`` [Wb], ``f_brake`` [N] friction brake force, ``f_cmd`` [N] driver force demand,
``distance`` [m], ``grade``, ``p_acc`` [W]). Rows are views into a buffer reused by the next call.

The external pack voltage (a float or one per period) is the bus voltage of the inverter in that
period and the voltage at which the period's power is drawn; the internal pack (the twin) still
carries the demanded current. Without it the inverter runs on the twin's voltage of the previous
period (the bus is the pack). Regeneration gives a negative pack current (charging).
"""

from __future__ import annotations

import math

import numpy as np

from . import hev_kernel as K
from .battery import cell_ocv
from .config import ResolvedTrial
from .plant_base import PlantBase


def build_parameters(rt: ResolvedTrial, fidelity: str) -> tuple[np.ndarray, int]:
    v = rt.vehicle
    m = v.machine
    d = v.drive
    tr = v.transmission
    b = v.body
    h = rt.step(fidelity)
    n_sub = max(1, int(round(rt.io_period(fidelity) / h)))
    P = np.zeros(K.P_SIZE)
    P[K.P_H] = h
    P[K.P_TIO] = n_sub * h
    P[K.P_RS] = m.rs
    P[K.P_RR] = m.rr
    P[K.P_LM] = m.lm
    P[K.P_LS] = m.lls + m.lm
    P[K.P_LR] = m.llr + m.lm
    P[K.P_PP] = m.poles / 2
    P[K.P_JM] = m.inertia
    P[K.P_LAMR] = m.rated_rotor_flux
    P[K.P_WBASE] = m.base_speed
    P[K.P_WMAX] = m.max_speed
    P[K.P_TMAX] = d.torque_limit
    P[K.P_PMAX] = d.power_limit
    P[K.P_IMAX] = d.current_limit
    P[K.P_BAND] = d.hysteresis_band
    P[K.P_RIGBT] = d.r_igbt
    P[K.P_VIGBT] = d.v_igbt
    P[K.P_RIPPLE] = 1.0
    P[K.P_TRIM] = d.mean_current_trim
    P[K.P_KP] = v.driver.kp
    P[K.P_KI] = v.driver.ki
    P[K.P_FF] = 1.0 if v.driver.feedforward else 0.0
    P[K.P_FMAX] = v.driver.max_force
    P[K.P_MASS] = b.mass
    P[K.P_RW] = b.wheel_radius
    P[K.P_HRCDA] = 0.5 * b.rho_air * b.c_drag * b.frontal_area
    P[K.P_CRR] = b.rolling_resistance
    P[K.P_GRAV] = b.gravity
    P[K.P_JW] = b.wheel_inertia
    P[K.P_GRADE] = b.grade
    P[K.P_FD] = tr.final_drive
    P[K.P_ETAFD] = tr.final_drive_efficiency
    P[K.P_NGEAR] = len(tr.ratios)
    P[K.P_UPSHIFT] = tr.upshift_speed
    P[K.P_DNSHIFT] = tr.downshift_speed
    P[K.P_TSHIFT] = tr.shift_time
    for i, (r, e) in enumerate(zip(tr.ratios, tr.efficiencies, strict=True)):
        P[K.P_RATIO0 + i] = r
        P[K.P_ETA0 + i] = e
    br = v.brakes
    P[K.P_PREGEN] = br.regen_power_limit
    P[K.P_IREGEN] = br.regen_current_limit
    P[K.P_VREGEN] = br.regen_min_speed
    P[K.P_TBRAKE] = br.max_brake_torque
    P[K.P_PACC] = v.loads.accessories
    P[K.P_NSER] = v.pack.n_series
    P[K.P_MPAR] = v.pack.m_parallel
    P[K.P_AMB] = v.pack.ambient_temperature
    P[K.P_IPACKMAX] = v.pack.max_pack_current
    P[K.P_VMINCELL] = v.pack.min_cell_voltage
    P[K.P_SOCSTOP] = rt.mission.soc_stop
    return P, n_sub


class HevPlant(PlantBase):
    """The HEV plant of a resolved trial at one fidelity (see the module docstring)."""

    kind = 'hev_vehicle'
    kernel = K
    parameters = staticmethod(build_parameters)

    def _setup(self, rt: ResolvedTrial) -> None:
        """The drive cycle and the rest of the initial state (bus at the pack's OCV)."""
        cyc = rt.mission.schedule()
        self.cycle = cyc
        self.sp_t = np.ascontiguousarray(cyc.time, dtype=np.float64)
        self.sp_v = np.ascontiguousarray(cyc.speed, dtype=np.float64)
        self.sp_g = np.ascontiguousarray(cyc.grade, dtype=np.float64)
        self.X[K.X_CE] = 1.0
        self.X[K.X_VBAT] = rt.vehicle.pack.n_series * float(cell_ocv(self.CP, self.cell))

    # state ---------------------------------------------------------------------------------
    @property
    def gear(self) -> int:
        """Engaged gear, 1-based."""
        return int(self.XI[K.XI_GEAR]) + 1

    def magnetic_energy(self) -> float:
        """Energy stored in the machine's inductances now [J]."""
        X = self.X
        if self.mode == K.MODE_AVERAGED:
            return float(X[K.X_WMAG])
        P = self.P
        lm, ls, lr = P[K.P_LM], P[K.P_LS], P[K.P_LR]
        dd = ls * lr - lm * lm
        w = 0.0
        for a, b in ((K.X_LSA, K.X_LRA), (K.X_LSB, K.X_LRB)):
            i_s = (lr * X[a] - lm * X[b]) / dd
            i_r = (ls * X[b] - lm * X[a]) / dd
            w += X[a] * i_s + X[b] * i_r
        return 0.75 * float(w)

    def kinetic_energy(self) -> float:
        """Vehicle, wheels and rotor [J]."""
        m_eff = K.effective_mass(self.P, int(self.XI[K.XI_GEAR]))
        return 0.5 * float(m_eff) * float(self.X[K.X_V]) ** 2

    def energies(self) -> dict[str, float]:
        X = self.X
        return {
            'battery_j': float(X[K.X_E_BAT]),
            'bus_j': float(X[K.X_E_BUS]),
            'charge_c': float(X[K.X_Q_BAT]),
            'aux_j': float(X[K.X_E_ACC]),
            'regen_j': float(X[K.X_E_REGEN]),
            'stator_copper_loss_j': float(X[K.X_E_CUS]),
            'rotor_copper_loss_j': float(X[K.X_E_CUR]),
            'copper_loss_j': float(X[K.X_E_CUS] + X[K.X_E_CUR]),
            'inverter_loss_j': float(X[K.X_E_INV]),
            'shaft_j': float(X[K.X_E_SHAFT]),
            'shaft_abs_j': float(X[K.X_E_SHAFT_ABS]),
            'transmission_loss_j': float(X[K.X_E_TRANS]),
            'wheel_j': float(X[K.X_E_WHEEL]),
            'aero_j': float(X[K.X_E_AERO]),
            'rolling_j': float(X[K.X_E_ROLL]),
            'grade_j': float(X[K.X_E_GRADE]),
            'friction_brake_j': float(X[K.X_E_BRAKE]),
            'shift_loss_j': float(X[K.X_E_SHIFT]),
            'battery_internal_loss_j': float(X[K.X_E_BATLOSS]),
        }

    def distance_m(self) -> float:
        return float(self.X[K.X_DIST])

    def trace_miss_kmh(self) -> float:
        """RMS of (speed - schedule) over the run so far [km/h]."""
        t = self.t
        return math.sqrt(float(self.X[K.X_ERR2]) / t) * 3.6 if t > 0 else 0.0

    def shifts(self) -> int:
        return int(self.XI[K.XI_NSHIFT])

    def run_summary(self, energies: dict[str, float]) -> dict:
        """Drive-cycle figures: distance, consumption, trace miss, the seed's per-string charge."""
        dist = self.distance_m()
        m_par = self.rt.vehicle.pack.m_parallel
        return {
            'cycle': self.rt.mission.cycle,
            'cycle_repeat': self.rt.mission.repeat,
            'schedule_distance_km': self.cycle.distance_m / 1000.0,
            'distance_km': dist / 1000.0,
            'energy_wh_per_km': energies['battery_j'] / 3.6 / dist if dist > 0 else math.nan,
            'trace_miss_kmh_rms': self.trace_miss_kmh(),
            'net_charge_c': energies['charge_c'],
            'charge_per_string_c': energies['charge_c'] / m_par,
            'regen_wh': energies['regen_j'] / 3600.0,
            'friction_brake_wh': energies['friction_brake_j'] / 3600.0,
            'shifts': self.shifts(),
        }


__all__ = ['HevPlant', 'build_parameters']
