"""Configuration models and loaders: UUV vehicles, missions, trials (pydantic, ``extra="forbid"``).

Dimensional values carry units (see :mod:`hail_msgs_py.units`). Everything is validated on load:
unknown keys, missing values, wrong units, out-of-range values and a plant step too large for the
switching model are rejected with a message that names the key (:class:`ConfigError`).

Trial files are open for later sections: the top level is ``kind, name, vehicle, mission, sim,
output`` plus any *registered* section (:func:`register_trial_section`). ``bench``, ``limits`` and
``timing`` are pre-registered as free-form mappings until their owners register a model for them;
any other unknown top-level key is rejected.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, ValidationInfo, model_validator

from hail_msgs_py.configio import (ConfigError, error_text, format_validation_error, read_yaml,
                                   resolve_config, validate)

from hail_msgs_py.limits import LimitsConfig, limits_errors
from hail_msgs_py.units import Q, QList

from .battery import CellParameters, load_cell_parameters


class _Strict(BaseModel):
    model_config = ConfigDict(extra='forbid', frozen=True)


# ------------------------------------------------------------------------------------------------
# vehicle
# ------------------------------------------------------------------------------------------------


class PackConfig(_Strict):
    cell: str = Field(description='cell parameter set name (config/packs) or YAML path')
    n_series: int = Field(ge=1, le=1000)
    m_parallel: int = Field(ge=1, le=10000)
    alt_n_series: int | None = Field(None, ge=1, description='seed Battery_number2 (second config, unused)')
    alt_m_parallel: int | None = Field(None, ge=1, description='seed Batt_num_par2 (unused)')
    initial_soc: float = Field(ge=0.0, le=1.0)
    soc_threshold: float = Field(ge=0.0, le=1.0)
    init_term_voltage: Q('V') = Field(gt=0.0, description='seed Init_term_voltage, per cell at initial SOC')
    cell_capacity: Q('C') = Field(gt=0.0, description='seed Q_bat_max (a charge per cell)')
    initial_temperature: Q('degC') = Field(25.0, ge=-40.0, le=80.0)
    ambient_temperature: Q('degC') = Field(25.0, ge=-40.0, le=80.0)
    trip_c_rate: float = Field(
        gt=0.0, le=100.0,
        description='runaway-current trip for the simulation, per cell in C (1C = cell_capacity per hour)',
    )
    min_cell_voltage: Q('V') = Field(2.5, ge=0.0, description='voltage-collapse floor for the power solve')

    @property
    def cell_1c_current(self) -> float:
        """One C of the cell [A]: its capacity in an hour."""
        return self.cell_capacity / 3600.0

    @property
    def max_pack_current(self) -> float:
        """The pack's runaway-current trip [A]: ``trip_c_rate`` x 1C x ``m_parallel``, so that it
        rescales with the pack (a fixed pack current would not: issue 17, 450 A was 2C per cell on
        7 x 111 but 5C on the seed's 14 x 44)."""
        return self.trip_c_rate * self.cell_1c_current * self.m_parallel


class HilConfig(_Strict):
    """Seed bench parameters (appendix A 'HIL sim parameters'), recorded. The test pack is the
    bench's (``test_series`` x ``test_parallel`` in the bench file), not the vehicle's: the
    seed's Cells_in_pack = 5 is the emulated bench's test_series."""

    undervolt: Q('V') = Field(gt=0.0)
    overvolt: Q('V') = Field(gt=0.0)
    dc_supply_current: Q('A') = Field(ge=0.0)
    prgm_trim: Q('A')
    cmd_quantization: Q('A') = Field(gt=0.0)
    gpib_sample_time: Q('s') = Field(gt=0.0)
    dc_load_addr: int = Field(ge=0)
    icmd2vprgm_trim: float = Field(gt=0.0, description='second term of Icmd2Vprgm_gain (1/1.012)')
    vmon2vpack_gain: float = Field(gt=0.0, description='V/V, 60/10*19.55/19.3742')


class PropellerConfig(_Strict):
    omega: QList('rad/s')
    torque: QList('N*m')
    efficiency: float = Field(gt=0.0, le=1.0)
    gear_ratio: float = Field(gt=0.0, description='table speed = gear_ratio * motor shaft speed')
    seed_gear_ratio: float = Field(gt=0.0, description='literal appendix G (not used, models.md 2)')

    @model_validator(mode='after')
    def _table(self):
        if len(self.omega) != len(self.torque):
            raise ValueError('omega and torque tables need the same length')
        if len(self.omega) < 2 or any(b <= a for a, b in zip(self.omega, self.omega[1:], strict=False)):
            raise ValueError('omega table must be strictly increasing with at least 2 points')
        if self.omega[0] != 0.0 or self.torque[0] != 0.0:
            raise ValueError('the propeller table must start at (0 rad/s, 0 N*m)')
        return self


class DriveConfig(_Strict):
    bus_voltage: Q('V') = Field(gt=0.0, description='motor bus after the second boost stage')
    intermediate_voltage: Q('V') = Field(gt=0.0, description='first boost stage output')
    boost_device_drop: Q('V') = Field(ge=0.0)
    r_igbt: Q('ohm') = Field(ge=0.0)
    v_igbt: Q('V') = Field(ge=0.0)
    v_dcmax: Q('V') = Field(gt=0.0, description='seed V_dcmax (conflicts with the 168 V bus; unused)')
    torque_limit: Q('N*m') = Field(gt=0.0)
    current_limit: Q('A') = Field(gt=0.0, description='seed IM_CL, switch (phase peak) current limit')
    current_regulator_gain: float = Field(gt=0.0, description='seed CR_gain (recorded)')
    hysteresis_band: Q('A') = Field(gt=0.0)
    field_weakening: bool = Field(
        True, description='Id* < 0 above the voltage limit (ours; the seed keeps Id* = 0, models.md 2)'
    )
    voltage_utilisation: float = Field(
        0.9, gt=0.0, le=1.0, description='fraction of (V_bus - 2 V_igbt)/sqrt(3) usable by the current loop'
    )
    speed_kp: float = Field(ge=0.0, description='N*m per m/s')
    speed_ki: float = Field(ge=0.0, description='N*m per m')


class MachineConfig(_Strict):
    ld: Q('H') = Field(gt=0.0)
    lq: Q('H') = Field(gt=0.0)
    bm: Q('N*m*s') = Field(ge=0.0)
    poles: int = Field(ge=2, le=100)
    seed_poles: int = Field(ge=2, description='literal appendix P (not used, models.md 2)')
    rs: Q('ohm') = Field(gt=0.0)
    flux: Q('Wb') = Field(gt=0.0)
    inertia: Q('kg*m^2') = Field(gt=0.0)

    @model_validator(mode='after')
    def _even(self):
        if self.poles % 2:
            raise ValueError('poles must be even')
        return self


class HullConfig(_Strict):
    init_speed: Q('m/s') = Field(ge=0.0)
    ambient_velocity: Q('m/s')
    fan_area: Q('m^2') = Field(ge=0.0, description='unused by eq. 4.8')
    prop_radius: Q('m') = Field(ge=0.0, description='unused by eq. 4.8')
    rho: Q('kg/m^3') = Field(gt=0.0)
    c_drag: float = Field(gt=0.0, le=5.0)
    frontal_area: Q('m^2') = Field(gt=0.0)
    gravity: Q('m/s^2') = Field(gt=0.0)
    total_mass: Q('kg') = Field(gt=0.0)
    effective_mass: Q('kg') = Field(gt=0.0)
    fg: float = Field(description='seed FG (unused)')
    mass_dynamics: bool = Field(False, description='integrate M dv/dt instead of the algebraic eq. 4.8')


LOAD_NAMES = (
    'active_sonar',
    'passive_sonar',
    'comm_gps',
    'floor_mapping',
    'ocean_characterization',
    'payload_deployment',
)


class LoadsConfig(_Strict):
    controls: Q('W') = Field(ge=0.0, description='P_controls, always on, battery side')
    active_sonar: Q('W') = Field(ge=0.0)
    passive_sonar: Q('W') = Field(ge=0.0)
    comm_gps: Q('W') = Field(ge=0.0)
    floor_mapping: Q('W') = Field(ge=0.0)
    ocean_characterization: Q('W') = Field(ge=0.0)
    payload_deployment: Q('W') = Field(ge=0.0)


class SeedTiming(_Strict):
    sample_time: Q('s') = Field(gt=0.0, description='seed T_sample (the trial sets the step)')
    io_period: Q('s') = Field(gt=0.0, description='seed T_quanser_sample')
    slower_decimation_period: Q('s') = Field(gt=0.0)
    faster_decimation_period: Q('s') = Field(gt=0.0)


# Boost stage ratios (UUV, models.md section 2). The seed's first stage runs its 7-cell pack's
# 21-28 V up to 84 V (seed chapter 4): a ratio of at most 4 (duty 0.75). Its model here is a device
# drop only (I_L = P / (V_in - V_drop)); a real boost stage also loses its inductor's and switch's
# resistance, a share that grows as the ratio squared (efficiency 1/(1 + M^2 R_x/R_load), Erickson &
# Maksimovic, Fundamentals of Power Electronics, ch. 3), so the model is the more optimistic the
# higher the ratio. Above the seed's 4: a warning. Above 8 (duty 0.875, that share four times the
# design's): refused, no single stage this model describes.
BOOST_RATIO_USUAL = 4.0
BOOST_RATIO_MAX = 8.0


class VehicleConfig(_Strict):
    kind: Literal['uuv_vehicle']
    mission_kind: ClassVar[str] = 'uuv_mission'  # the mission kind it runs
    name: str
    description: str = ''
    seed_timing: SeedTiming
    pack: PackConfig
    hil: HilConfig
    propeller: PropellerConfig
    drive: DriveConfig
    machine: MachineConfig
    hull: HullConfig
    loads: LoadsConfig

    @model_validator(mode='after')
    def _consistency(self):
        if self.drive.intermediate_voltage >= self.drive.bus_voltage:
            raise ValueError('drive.intermediate_voltage must be below drive.bus_voltage')
        if self.pack.soc_threshold >= self.pack.initial_soc:
            raise ValueError('pack.soc_threshold must be below pack.initial_soc')
        return self

    def cell(self) -> CellParameters:
        return load_cell_parameters(self.pack.cell)

    def switching_step_limit(self) -> float:
        """Largest step the switching model accepts (see :func:`switching_step_limit`)."""
        lmin = min(self.machine.ld, self.machine.lq)
        h_band = self.drive.hysteresis_band * lmin / ((2.0 / 3.0) * self.drive.bus_voltage)
        h_tau = 0.05 * lmin / self.machine.rs
        return min(h_band, h_tau)

    def trial_checks(self, mission: MissionConfig, cell: CellParameters) -> tuple[list[str], list[str]]:
        """This vehicle's checks of a trial with its cell: (errors, warnings), one line each.

        The boost stages (models.md section 2): each stage's ratio over the pack's whole voltage
        window (``n_series`` x the cell's rated cut-off .. charge voltage) against
        :data:`BOOST_RATIO_USUAL` and :data:`BOOST_RATIO_MAX`; then the least pack current the
        mission's top speed needs (:meth:`least_pack_current`) against the pack's trip and, per
        cell, against the cell's rated continuous discharge current."""
        errors: list[str] = []
        warnings: list[str] = []
        pk, d, r = self.pack, self.drive, cell.ratings
        v_lo, v_hi = pk.n_series * r.discharge_voltage_min_v, pk.n_series * r.charge_voltage_max_v
        if v_hi >= d.intermediate_voltage:
            errors.append(
                f'  pack.n_series: {pk.n_series} cells reach {v_hi:.1f} V at {r.charge_voltage_max_v:g} V '
                f'per cell, not below drive.intermediate_voltage {d.intermediate_voltage:g} V: a boost stage '
                'cannot step down'
            )
            return errors, warnings
        for key, v_in, v_out, what in (
            ('pack.n_series', (v_lo, v_hi), d.intermediate_voltage, 'drive.intermediate_voltage'),
            ('drive.intermediate_voltage', (d.intermediate_voltage,) * 2, d.bus_voltage, 'drive.bus_voltage'),
        ):
            m_hi, m_lo = v_out / v_in[0], v_out / v_in[1]
            span = f'{m_lo:.2f}' if m_lo == m_hi else f'{m_lo:.2f}-{m_hi:.2f}'
            src = (f'{pk.n_series}s x {pk.m_parallel}p of {cell.name} ({v_lo:.1f}-{v_hi:.1f} V)'
                   if key == 'pack.n_series' else f'{v_in[0]:g} V')
            drop = d.boost_device_drop / v_in[0]
            text = (f'{src} -> {what} {v_out:g} V needs a boost ratio of {span} (duty up to '
                    f'{1 - 1 / m_hi:.3f}); the {d.boost_device_drop:g} V device drop alone takes '
                    f'{100 * drop:.1f} % of the power at the low end')
            if m_hi > BOOST_RATIO_MAX:
                errors.append(f'  {key}: {text}, and the model leaves out the losses that grow as the '
                              f'ratio squared: above {BOOST_RATIO_MAX:g} it is not a converter this '
                              'model describes')
            elif m_hi > BOOST_RATIO_USUAL:
                warnings.append(f'  {key}: {text}: above the seed\'s design ratio {BOOST_RATIO_USUAL:g} '
                                '(21 V -> 84 V), where the device-drop model understates the loss')
        if errors:  # the current estimate needs a converter this model describes
            return errors, warnings
        i_min = self.least_pack_current(mission, v_lo)
        v_top = max(mission.speed_profile.speed)
        if i_min > pk.max_pack_current:
            errors.append(
                f'  pack.trip_c_rate: the mission\'s {v_top:.3f} m/s needs at least {i_min:.1f} A from the '
                f'pack at its {v_lo:.1f} V cut-off, above the trip {pk.trip_c_rate:g}C x {pk.m_parallel} = '
                f'{pk.max_pack_current:.1f} A: the run would trip'
            )
        elif i_min / pk.m_parallel > r.discharge_current_max_a:
            warnings.append(
                f'  pack.m_parallel: the mission\'s {v_top:.3f} m/s needs at least '
                f'{i_min / pk.m_parallel:.2f} A per cell at the {v_lo:.1f} V cut-off ({i_min:.1f} A over '
                f'{pk.m_parallel} strings), above {cell.name}\'s rated continuous '
                f'{r.discharge_current_max_a:g} A'
            )
        return errors, warnings

    def least_pack_current(self, mission: MissionConfig, v_pack: float) -> float:
        """A lower bound of the pack current [A] at the mission's top speed with the pack at
        ``v_pack``: the water's power by eq. 4.8 (``0.5 rho Cd A (v - Va)^3``, the propeller
        efficiency on it) through both boost stages' device drops, plus the control power; the
        machine and inverter losses and the payload only add to it."""
        h, d = self.hull, self.drive
        v_rel = max(max(mission.speed_profile.speed) - h.ambient_velocity, 0.0)
        p_shaft = 0.5 * h.rho * h.c_drag * h.frontal_area * v_rel**3 / self.propeller.efficiency
        p_mid = p_shaft * d.intermediate_voltage / (d.intermediate_voltage - d.boost_device_drop)
        return p_mid / (v_pack - d.boost_device_drop) + self.loads.controls / v_pack


# ------------------------------------------------------------------------------------------------
# HEV vehicle and drive-cycle mission (``kind: hev_vehicle`` / ``hev_mission``; docs/models.md HEV)
# ------------------------------------------------------------------------------------------------


class InductionMachineConfig(_Strict):
    rs: Q('ohm') = Field(gt=0.0)
    rr: Q('ohm') = Field(gt=0.0, description='rotor resistance referred to the stator')
    lls: Q('H') = Field(gt=0.0, description='stator leakage inductance')
    llr: Q('H') = Field(gt=0.0, description='rotor leakage inductance')
    lm: Q('H') = Field(gt=0.0, description='magnetising inductance')
    poles: int = Field(ge=2, le=100)
    inertia: Q('kg*m^2') = Field(gt=0.0, description='rotor inertia')
    rated_rotor_flux: Q('Wb') = Field(gt=0.0, description='rotor flux command below base speed (peak)')
    base_speed: Q('rad/s') = Field(gt=0.0, description='field weakening above this shaft speed')
    max_speed: Q('rad/s') = Field(gt=0.0)

    @model_validator(mode='after')
    def _check(self):
        if self.poles % 2:
            raise ValueError('poles must be even')
        if self.base_speed >= self.max_speed:
            raise ValueError('base_speed must be below max_speed')
        return self

    @property
    def sigma_ls(self) -> float:
        ls, lr = self.lls + self.lm, self.llr + self.lm
        return ls - self.lm**2 / lr


class ImDriveConfig(_Strict):
    r_igbt: Q('ohm') = Field(ge=0.0)
    v_igbt: Q('V') = Field(ge=0.0)
    hysteresis_band: Q('A') = Field(gt=0.0)
    current_limit: Q('A') = Field(gt=0.0, description='stator current amplitude limit (phase peak)')
    torque_limit: Q('N*m') = Field(gt=0.0, description='below base speed')
    power_limit: Q('W') = Field(gt=0.0, description='shaft power limit above base speed')
    mean_current_trim: float = Field(
        0.5, ge=0.0, lt=2.0, description='per I/O period: integrates out the hysteresis loop mean error'
    )


class TransmissionConfig(_Strict):
    ratios: list[float] = Field(min_length=1, max_length=8, description='gear ratios, first gear first')
    efficiencies: list[float] = Field(min_length=1, max_length=8, description='per gear')
    final_drive: float = Field(gt=0.0)
    final_drive_efficiency: float = Field(gt=0.0, le=1.0)
    upshift_speed: Q('rad/s') = Field(gt=0.0, description='motor speed above which it shifts up')
    downshift_speed: Q('rad/s') = Field(gt=0.0, description='motor speed below which it shifts down')
    shift_time: Q('s') = Field(ge=0.0, le=2.0, description='torque interruption after a shift')

    @model_validator(mode='after')
    def _check(self):
        r = self.ratios
        if len(self.efficiencies) != len(r):
            raise ValueError('ratios and efficiencies need the same length')
        if any(not 0.0 < e <= 1.0 for e in self.efficiencies):
            raise ValueError('efficiencies must be in (0, 1]')
        if any(x <= 0.0 for x in r) or any(b >= a for a, b in zip(r, r[1:], strict=False)):
            raise ValueError('ratios must be positive and strictly decreasing')
        if self.downshift_speed >= self.upshift_speed:
            raise ValueError('downshift_speed must be below upshift_speed')
        for a, b in zip(r, r[1:], strict=False):
            # after an upshift at upshift_speed the motor must land clear above downshift_speed
            if self.upshift_speed * b / a <= 1.05 * self.downshift_speed:
                raise ValueError(
                    f'ratio step {a:g} -> {b:g} would hunt: upshift_speed * {b:g}/{a:g} must exceed '
                    '1.05 downshift_speed'
                )
        return self


class BodyConfig(_Strict):
    mass: Q('kg') = Field(gt=0.0)
    c_drag: float = Field(gt=0.0, le=2.0)
    frontal_area: Q('m^2') = Field(gt=0.0)
    rho_air: Q('kg/m^3') = Field(gt=0.0)
    rolling_resistance: float = Field(ge=0.0, le=0.05)
    wheel_radius: Q('m') = Field(gt=0.05, le=1.0)
    wheel_inertia: Q('kg*m^2') = Field(ge=0.0, description='all four wheels')
    gravity: Q('m/s^2') = Field(gt=0.0)
    grade: float = Field(0.0, ge=-0.3, le=0.3, description='constant road grade added to the cycle grade')


class BrakesConfig(_Strict):
    regen_power_limit: Q('W') = Field(ge=0.0)
    regen_current_limit: Q('A') = Field(ge=0.0, description='pack charge current limit for regeneration')
    regen_min_speed: Q('m/s') = Field(ge=0.0, description='regeneration fades out linearly below this')
    max_brake_torque: Q('N*m') = Field(gt=0.0, description='friction brakes, all wheels')


class DriverConfig(_Strict):
    kp: float = Field(ge=0.0, description='N per m/s')
    ki: float = Field(ge=0.0, description='N per m')
    feedforward: bool = Field(True, description='add m_eff * (schedule acceleration) to the force demand')
    max_force: float = Field(gt=0.0, description='N, clamp of the force demand and integrator')


class HevLoadsConfig(_Strict):
    accessories: Q('W') = Field(ge=0.0, description='constant, from the pack bus')


class HevVehicleConfig(_Strict):
    kind: Literal['hev_vehicle']
    mission_kind: ClassVar[str] = 'hev_mission'  # the mission kind it runs
    name: str
    description: str = ''
    pack: PackConfig
    machine: InductionMachineConfig
    drive: ImDriveConfig
    transmission: TransmissionConfig
    body: BodyConfig
    brakes: BrakesConfig
    driver: DriverConfig
    loads: HevLoadsConfig

    @model_validator(mode='after')
    def _consistency(self):
        if self.pack.soc_threshold >= self.pack.initial_soc:
            raise ValueError('pack.soc_threshold must be below pack.initial_soc')
        ids = self.machine.rated_rotor_flux / self.machine.lm
        if ids >= self.drive.current_limit:
            raise ValueError('drive.current_limit must exceed the magnetising current rated_rotor_flux/lm')
        return self

    def cell(self) -> CellParameters:
        return load_cell_parameters(self.pack.cell)

    def switching_step_limit(self) -> float:
        """Largest step the switching model accepts (see :func:`switching_step_limit`)."""
        m = self.machine
        vmax = self.pack.n_series * HEV_MAX_CELL_VOLTAGE
        h_band = self.drive.hysteresis_band * m.sigma_ls / ((2.0 / 3.0) * vmax)
        h_tau = 0.05 * m.sigma_ls / m.rs
        h_rot = 0.05 / (m.max_speed * m.poles / 2)
        return min(h_band, h_tau, h_rot)

    def trial_checks(self, mission: HevMissionConfig, cell: CellParameters) -> tuple[list[str], list[str]]:
        """This vehicle's checks of a trial with its cell: (errors, warnings), one line each."""
        errors: list[str] = []
        warnings: list[str] = []
        tr = self.transmission
        m = self.machine
        v_top = mission.schedule().max_speed
        w_top = v_top * tr.ratios[-1] * tr.final_drive / self.body.wheel_radius
        if w_top > m.max_speed:
            errors.append(
                f'  mission.cycle: {v_top * 3.6:.1f} km/h needs {w_top * 30 / 3.141592653589793:.0f} '
                f'rpm in top gear, above machine.max_speed ({m.max_speed * 30 / 3.141592653589793:.0f} rpm)'
            )
        if tr.upshift_speed > m.max_speed:
            errors.append('  transmission.upshift_speed: above machine.max_speed')
        pk, br = self.pack, self.brakes
        if br.regen_current_limit > pk.max_pack_current:
            errors.append(
                f'  brakes.regen_current_limit: {br.regen_current_limit:g} A is above the pack trip '
                f'pack.trip_c_rate {pk.trip_c_rate:g}C x {pk.m_parallel} = {pk.max_pack_current:.1f} A: '
                'regeneration would trip the run'
            )
        return errors, warnings


class HevMissionConfig(_Strict):
    kind: Literal['hev_mission']
    name: str
    description: str = ''
    cycle: str = Field(description='udds, hwfet, us06, ftp75 or a CSV path')
    repeat: int = Field(1, ge=1, le=1000)
    soc_stop: float = Field(ge=0.0, le=1.0)
    duration: Q('s') | None = Field(None, gt=0.0, description='default: the cycle length times repeat')

    @model_validator(mode='after')
    def _duration(self):
        from .cycles import load_cycle

        try:
            c = load_cycle(self.cycle)
        except (FileNotFoundError, ValueError) as e:
            raise ValueError(f'cycle: {e}') from None
        if self.duration is None:
            object.__setattr__(self, 'duration', c.duration * self.repeat)
        return self

    def schedule(self):
        from .cycles import load_cycle

        return load_cycle(self.cycle).repeated(self.repeat)


# ------------------------------------------------------------------------------------------------
# mission
# ------------------------------------------------------------------------------------------------


class LoadInterval(_Strict):
    load: Literal[LOAD_NAMES]  # type: ignore[valid-type]
    start: Q('s') = Field(ge=0.0)
    end: Q('s')
    repeat_every: Q('s') | None = Field(None, gt=0.0, description='repeat the interval with this period')

    @model_validator(mode='after')
    def _order(self):
        if self.end <= self.start:
            raise ValueError('end must be after start')
        if self.repeat_every is not None and self.repeat_every < self.end - self.start:
            raise ValueError('repeat_every must be at least end - start')
        return self


class SpeedProfile(_Strict):
    time: QList('s')
    speed: QList('m/s')
    interpolation: Literal['linear', 'step'] = 'linear'

    @model_validator(mode='after')
    def _check(self):
        if len(self.time) != len(self.speed):
            raise ValueError('time and speed need the same length')
        if self.time[0] != 0.0 or any(b <= a for a, b in zip(self.time, self.time[1:], strict=False)):
            raise ValueError('time must start at 0 and increase strictly')
        if any(v < 0.0 or v > 10.0 for v in self.speed):
            raise ValueError('speed must be within [0, 10] m/s')
        return self


class MissionConfig(_Strict):
    kind: Literal['uuv_mission']
    name: str
    description: str = ''
    duration: Q('s') = Field(gt=0.0, le=30 * 86400.0)
    soc_stop: float = Field(ge=0.0, le=1.0)
    speed_profile: SpeedProfile
    payload_schedule: list[LoadInterval] = Field(default_factory=list)


# ------------------------------------------------------------------------------------------------
# trial
# ------------------------------------------------------------------------------------------------


class SimSection(_Strict):
    fidelity: Literal['switching', 'averaged'] = 'switching'
    switching_step: Q('s') = Field(gt=0.0, le=1e-3)
    averaged_step: Q('s') = Field(gt=0.0, le=0.1)
    io_period: Q('s') = Field(gt=0.0, le=1.0)
    averaged_io_period: Q('s') | None = Field(
        None, gt=0.0, le=1.0, description='I/O period for the averaged plant'
    )
    block_samples: int = Field(1, ge=1, le=1000, description=(
        'realtime HAIL: I/O periods per demand/feedback block (1: one exchange per period)'))
    battery_source: Literal['internal', 'external'] = 'internal'


class OutputSection(_Strict):
    dir: str = 'out'
    decimation_period: Q('s') = Field(1.0, gt=0.0)
    plots: bool = True
    progress: bool = True


# the supervisor's limits are part of the contract: validated with the trial, before anything runs
_TRIAL_SECTIONS: dict[str, type[BaseModel] | None] = {'bench': None, 'limits': LimitsConfig, 'timing': None}


def register_trial_section(name: str, model: type[BaseModel] | None) -> None:
    """Allow a top-level trial section ``name``, validated by ``model`` (None = free-form mapping)."""
    if name in TrialConfig.model_fields:
        raise ValueError(f'{name!r} is a core trial key')
    _TRIAL_SECTIONS[name] = model


class TrialConfig(BaseModel):
    """A trial: vehicle + mission + sim settings + output, plus registered sections."""

    model_config = ConfigDict(extra='allow', frozen=True)

    kind: Literal['trial']
    name: str
    description: str = ''
    vehicle: str
    mission: str
    cell: str | None = Field(None, description="cell parameter set in place of the vehicle's pack.cell")
    test_cell: str | None = Field(
        None, description="the bench's test cell, where it is not the sim pack's cell (a candidate's "
        'fitted model flown against the cell it models): without it such a trial is refused')
    initial_soc_from: Literal['vehicle', 'test_pack_ocv'] = Field(
        'vehicle', description="the sim pack's initial SOC: the vehicle's pack.initial_soc, or (HAIL) "
        "the SOC at which the sim cell's open-circuit voltage reads the test pack's, measured by the "
        'bridge at activation (0 A): a candidate\'s fitted model started where the real pack is, '
        'not at a SOC of its own scale')
    sim: SimSection
    output: OutputSection = OutputSection()

    @model_validator(mode='before')
    @classmethod
    def _sections(cls, data: Any, info: ValidationInfo) -> Any:
        if isinstance(data, dict):
            for key, val in list(data.items()):
                if key in cls.model_fields:
                    continue
                if key not in _TRIAL_SECTIONS:
                    raise ValueError(f'unknown key {key!r} (registered sections: {sorted(_TRIAL_SECTIONS)})')
                model = _TRIAL_SECTIONS[key]
                if model is None:
                    if not isinstance(val, dict):
                        raise ValueError(f'section {key!r} must be a mapping')
                else:
                    try:
                        data = {**data, key: model.model_validate(val or {}, context=info.context)}
                    except ValidationError as e:
                        raise ValueError('; '.join(
                            f"{'.'.join(str(p) for p in (key, *err['loc']))}: "
                            f"{'unknown key' if err['type'] == 'extra_forbidden' else error_text(err)}"
                            for err in e.errors())) from None
        return data

    def section(self, name: str) -> Any:
        return (self.model_extra or {}).get(name)


class ResolvedTrial(BaseModel):
    """A trial with its vehicle, mission and cell loaded and cross-checked."""

    model_config = ConfigDict(frozen=True, arbitrary_types_allowed=True)

    trial: TrialConfig
    vehicle: VehicleConfig | HevVehicleConfig
    mission: MissionConfig | HevMissionConfig
    cell: CellParameters
    source: str = ''
    warnings: tuple[str, ...] = ()  # 'key: text' for what is merely unusual (errors refuse the trial)

    @property
    def fidelity(self) -> str:
        return self.trial.sim.fidelity

    def step(self, fidelity: str | None = None) -> float:
        f = fidelity or self.fidelity
        return self.trial.sim.switching_step if f == 'switching' else self.trial.sim.averaged_step

    def io_period(self, fidelity: str | None = None) -> float:
        """The I/O period the trial asks for (the plant runs a whole number of steps:
        :meth:`steps_per_period`)."""
        f = fidelity or self.fidelity
        if f == 'averaged' and self.trial.sim.averaged_io_period is not None:
            return self.trial.sim.averaged_io_period
        return self.trial.sim.io_period

    def steps_per_period(self, fidelity: str | None = None) -> int:
        """Plant steps per I/O period: the requested period rounded to whole steps (validation
        accepted it only if close)."""
        return max(1, int(round(self.io_period(fidelity) / self.step(fidelity))))

    def dump(self) -> dict:
        """The resolved configuration as SI numbers (the run manifest's ``resolved``):
        :func:`trial_from_resolved` rebuilds this trial from it, bit for bit."""
        return {'trial': self.trial.model_dump(mode='json'), 'vehicle': self.vehicle.model_dump(mode='json'),
                'mission': self.mission.model_dump(mode='json'), 'cell': self.cell.model_dump(mode='json')}


# ------------------------------------------------------------------------------------------------
# loading
# ------------------------------------------------------------------------------------------------


# the vehicle and mission kinds: a config file's ``kind`` -> its model (a vehicle model names the
# mission kind it runs in ``mission_kind``; the plant of each vehicle kind: hail_sim.vehicles)
VEHICLE_KINDS: dict[str, type[VehicleConfig | HevVehicleConfig]] = {
    'uuv_vehicle': VehicleConfig,
    'hev_vehicle': HevVehicleConfig,
}
MISSION_KINDS: dict[str, type[MissionConfig | HevMissionConfig]] = {
    'uuv_mission': MissionConfig,
    'hev_mission': HevMissionConfig,
}


def load_vehicle(name_or_path: str | Path) -> VehicleConfig | HevVehicleConfig:
    path = resolve_config(name_or_path, 'vehicles')
    data = read_yaml(path)
    model = VEHICLE_KINDS.get(data.get('kind'), VehicleConfig)  # an unknown kind: the UUV model says so
    return validate(model, data, str(path))


def load_mission(name_or_path: str | Path) -> MissionConfig | HevMissionConfig:
    path = resolve_config(name_or_path, 'missions')
    data = read_yaml(path)
    model = MISSION_KINDS.get(data.get('kind'), MissionConfig)
    return validate(model, data, str(path))


HEV_MAX_CELL_VOLTAGE = 4.2  # the bus is the pack: its highest voltage sets the current slew


def switching_step_limit(vehicle: VehicleConfig | HevVehicleConfig) -> float:
    """Largest step the switching model accepts: the current may move at most one hysteresis band
    per step, (2/3) V_bus h / L <= band, and h must resolve the electrical time constant L/r.
    For the induction machine L is the transient inductance sigma Ls, V_bus the full-charge pack
    voltage, and h must also resolve the electrical rotation at top speed (omega_e h <= 0.05)."""
    return vehicle.switching_step_limit()


def _dirs_relative(name: str, base: Path) -> str | Path:
    p = Path(name)
    if p.suffix in ('.yaml', '.yml') and not p.is_absolute() and (base / p).exists():
        return base / p
    return name


def pack_with_cell(pack: PackConfig, name: str, cell: CellParameters, own: CellParameters) -> dict:
    """The pack's fields with the cell ``name`` (loaded: ``cell``) in place of its own (``own``):
    the vehicle file records its own cell's capacity and initial voltage only to cross-check them,
    so another cell brings its own (a trial's ``cell:``, a sweep's case)."""
    fields = {**pack.model_dump(), 'cell': name}
    if cell.name != own.name:
        fields.update(cell_capacity=cell.capacity_c, init_term_voltage=cell.ocv(pack.initial_soc))
    return fields


def with_initial_soc(rt: ResolvedTrial, soc: float) -> ResolvedTrial:
    """``rt`` with its pack starting at ``soc`` (initial_soc_from: test_pack_ocv), cross-checked
    again (ConfigError, e.g. a start at or below the mission's soc_stop)."""
    data = rt.vehicle.model_dump()
    data['pack'] = {**data['pack'], 'initial_soc': float(soc), 'init_term_voltage': rt.cell.ocv(soc)}
    vehicle = validate(type(rt.vehicle), data, f'{rt.source}: vehicle (initial SOC {soc:.4f})', {'si': True})
    return check_trial(rt.trial, vehicle, rt.mission, rt.cell, rt.source)


def resolve_trial(trial: TrialConfig, base_dir: Path | None = None, source: str = '<trial>') -> ResolvedTrial:
    base = base_dir or Path.cwd()
    try:
        vehicle = load_vehicle(_dirs_relative(trial.vehicle, base))
        mission = load_mission(_dirs_relative(trial.mission, base))
        cell = load_cell_parameters(_dirs_relative(trial.cell or vehicle.pack.cell, base))
        if trial.cell is not None:  # the trial's cell replaces the vehicle's, everywhere it is named
            own = load_cell_parameters(_dirs_relative(vehicle.pack.cell, base))
            pack = validate(PackConfig, pack_with_cell(vehicle.pack, trial.cell, cell, own),
                            f'{source}: pack (cell {trial.cell})', {'si': True})
            vehicle = vehicle.model_copy(update={'pack': pack})
    except FileNotFoundError as e:
        raise ConfigError(f'{source}: {e}') from None
    except ValidationError as e:
        raise ConfigError(format_validation_error(e, 'pack.cell')) from None
    return check_trial(trial, vehicle, mission, cell, source)


def check_trial(trial: TrialConfig, vehicle: VehicleConfig | HevVehicleConfig,
                mission: MissionConfig | HevMissionConfig, cell: CellParameters,
                source: str = '<trial>') -> ResolvedTrial:
    """A trial from its loaded vehicle, mission and cell (the vehicle's pack already naming that
    cell), cross-checked: what :func:`resolve_trial` does after loading the files (a design sweep
    loads each file once and checks every case, hail_sim.sweep). :class:`ConfigError` naming each
    bad key otherwise."""
    if mission.kind != vehicle.mission_kind:
        pairs = ', '.join(f'{k} needs a {m.mission_kind}' for k, m in VEHICLE_KINDS.items())
        raise ConfigError(f'{source}: mission: a {mission.kind} cannot run on a {vehicle.kind} ({pairs})')
    sim = trial.sim
    errors = []
    hmax = switching_step_limit(vehicle)
    if sim.switching_step > hmax * (1.0 + 1e-12):
        errors.append(
            f'  sim.switching_step: {sim.switching_step * 1e6:.3g} us is too large for the switching model '
            f'(limit {hmax * 1e6:.3g} us: (2/3) V_bus h / L must not exceed drive.hysteresis_band)'
        )
    for key, period, step in (
        ('sim.io_period', sim.io_period, sim.switching_step),
        ('sim.io_period', sim.io_period, sim.averaged_step),
        ('sim.averaged_io_period', sim.averaged_io_period, sim.averaged_step),
    ):
        if period is None:
            continue
        if key == 'sim.io_period' and step == sim.averaged_step and sim.averaged_io_period is not None:
            continue
        n = period / step
        if n < 0.999:
            errors.append(f'  {key}: must be at least one plant step ({step:g} s)')
        elif abs(n - round(n)) > 1e-6 * n and abs(round(n) * step - period) > 0.02 * period:
            errors.append(f'  {key}: {period:g} s is not close to a whole number of {step:g} s steps')
    # the averaged plant's mechanics are semi-implicit and stable at any step; its speed loop runs
    # at the I/O period: keep that below the vehicle's slowest dynamics
    if sim.averaged_io_period is not None and sim.averaged_io_period > 0.5:
        errors.append('  sim.averaged_io_period: must be <= 0.5 s for the speed loop')
    init_v = cell.ocv(vehicle.pack.initial_soc)
    if abs(init_v - vehicle.pack.init_term_voltage) > 0.01:
        errors.append(
            f'  pack.init_term_voltage: {vehicle.pack.init_term_voltage:.6f} V disagrees with cell '
            f'{cell.name} Voc({vehicle.pack.initial_soc}) = {init_v:.6f} V'
        )
    if abs(cell.capacity_c - vehicle.pack.cell_capacity) > 1e-6 * cell.capacity_c:
        errors.append(f'  pack.cell_capacity: {vehicle.pack.cell_capacity} C disagrees with cell {cell.name}')
    if mission.soc_stop >= vehicle.pack.initial_soc:
        errors.append('  mission.soc_stop: must be below pack.initial_soc')
    vehicle_errors, warnings = vehicle.trial_checks(mission, cell)
    errors += vehicle_errors
    # the pack's trip per cell (both kinds): one that fires inside the cell's rating stops runs the
    # cell could deliver
    pk = vehicle.pack
    trip_cell = pk.trip_c_rate * pk.cell_1c_current
    if trip_cell < cell.ratings.discharge_current_max_a:
        warnings.append(
            f'  pack.trip_c_rate: {pk.trip_c_rate:g}C is {trip_cell:.2f} A per cell '
            f'({pk.max_pack_current:.1f} A for {pk.m_parallel} strings), below {cell.name}\'s rated '
            f'continuous {cell.ratings.discharge_current_max_a:g} A: the run stops inside the cell\'s rating'
        )
    # the supervisor's limits against the trial's own cell (no bench here: the widest temperature
    # range it has; the run resolver checks them against the bench's test cell too)
    limits = trial.section('limits') or LimitsConfig()
    errors += [f'  {e}' for e in limits_errors(limits, cell.ratings, cell.name, charging=False)]
    if errors:
        raise ConfigError(f'invalid configuration in {source}:\n' + '\n'.join(errors))
    return ResolvedTrial(trial=trial, vehicle=vehicle, mission=mission, cell=cell, source=source,
                         warnings=tuple(w.strip() for w in warnings))


def load_trial(name_or_path: str | Path, overrides: dict[str, Any] | None = None) -> ResolvedTrial:
    """Load, validate and resolve a trial (built-in name or path). ``overrides`` are merged into
    the trial's ``sim`` section (e.g. ``{"fidelity": "averaged"}``) before validation."""
    path = resolve_config(name_or_path, 'trials')
    data = read_yaml(path)
    if overrides:
        data = {**data, 'sim': {**(data.get('sim') or {}), **overrides}}
    trial = validate(TrialConfig, data, str(path))
    return resolve_trial(trial, base_dir=path.parent, source=str(path))


def trial_from_dict(data: dict, base_dir: Path | None = None, source: str = '<dict>') -> ResolvedTrial:
    trial = validate(TrialConfig, data, source)
    return resolve_trial(trial, base_dir=base_dir, source=source)


def trial_from_resolved(resolved: dict, source: str = '<manifest>') -> ResolvedTrial:
    """A trial from a run manifest's ``resolved`` configs (:meth:`ResolvedTrial.dump`): SI numbers,
    no file read but the drive cycles'. It was checked when the manifest was resolved."""
    si = {'si': True}
    vdata, mdata = resolved['vehicle'], resolved['mission']
    pk = vdata.get('pack') or {}
    if 'max_pack_current' in pk and 'trip_c_rate' not in pk:  # a manifest from before issue 17
        rest = {k: v for k, v in pk.items() if k != 'max_pack_current'}
        rest['trip_c_rate'] = pk['max_pack_current'] / (pk['cell_capacity'] / 3600.0 * pk['m_parallel'])
        vdata = {**vdata, 'pack': rest}
    vmodel = HevVehicleConfig if vdata.get('kind') == 'hev_vehicle' else VehicleConfig
    mmodel = HevMissionConfig if mdata.get('kind') == 'hev_mission' else MissionConfig
    return ResolvedTrial(trial=validate(TrialConfig, resolved['trial'], f'{source}: resolved.trial', si),
                         vehicle=validate(vmodel, vdata, f'{source}: resolved.vehicle', si),
                         mission=validate(mmodel, mdata, f'{source}: resolved.mission', si),
                         cell=validate(CellParameters, resolved['cell'], f'{source}: resolved.cell', si),
                         source=source)


def knots(v: float) -> float:
    return v * 3600.0 / 1852.0


__all__ = [
    'ConfigError',
    'VehicleConfig',
    'MissionConfig',
    'HevVehicleConfig',
    'HevMissionConfig',
    'TrialConfig',
    'ResolvedTrial',
    'load_vehicle',
    'load_mission',
    'load_trial',
    'resolve_trial',
    'check_trial',
    'trial_from_dict',
    'trial_from_resolved',
    'register_trial_section',
    'with_initial_soc',
    'switching_step_limit',
    'VEHICLE_KINDS',
    'MISSION_KINDS',
    'knots',
]
