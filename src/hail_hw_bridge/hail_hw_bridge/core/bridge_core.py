"""BridgeCore: one I/O period of the hardware bridge, the safety chain and the safe state.

Plain Python (no rclpy); the lifecycle node is a thin adapter. Per demand:

    sim pack current --eq 2.1--> test-pack current --clamp/slew--> + supply --> load command
    --quantise--> set_and_measure (one round trip) --> median filter --eq 2.2--> sim pack volts

with the thermal trip (LM35, 45 C), two-tier voltage limits, readback plausibility, stuck
readings and the command watchdog. Any trip or instrument error drives every instrument to the
safe state (supply output off, then load current 0 and input off) and is latched with a reason.

Currents here are positive when discharging (as :mod:`hail_msgs_py.records`).
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field

from ..errors import InstrumentError
from ..interfaces import DCLoad, DCSupply, LoadLimits, SupplyLimits
from .command import CommandPath, seed_upper_limit
from .filters import RunningMedian
from .protection import CommandWatchdog, Plausibility, ThermalTrip, VoltageLimits
from .scaling import PackScaling

# PackHealth values (same numbers as sensor_msgs/BatteryState and hail_msgs_py.records)
GOOD, OVERHEAT, DEAD, OVERVOLTAGE, UNSPEC_FAILURE, WATCHDOG = 1, 2, 3, 4, 5, 7
LOCKSTEP_WATCHDOG_S = 2.0
HEALTH_NAMES = {1: 'GOOD', 2: 'OVERHEAT', 3: 'DEAD', 4: 'OVERVOLTAGE', 5: 'UNSPEC_FAILURE',
                7: 'WATCHDOG_TIMER_EXPIRE'}


@dataclass
class Trip:
    health: int
    reason: str
    t_ns: int
    safe_state_problems: list[str] = field(default_factory=list)

    @property
    def name(self) -> str:
        return HEALTH_NAMES.get(self.health, str(self.health))


@dataclass(frozen=True, slots=True)
class BridgeSample:
    stamp_ns: int
    demand_a: float          # sim pack, + discharge
    test_cmd_a: float        # clamped test-pack current
    load_cmd_a: float        # what went to the load
    v_raw: float             # test pack, unfiltered
    i_load: float            # load current readback (NaN if the load does not measure it)
    i_test: float            # test-pack current estimate (load - supply)
    v_filt: float            # test pack, median filtered
    v_sim: float             # filtered, scaled to the sim pack (eq. 2.2)
    i_sim: float             # i_test scaled to the sim pack
    temperature_c: float
    health: int
    load_on: bool


@dataclass
class Instruments:
    load: DCLoad
    supply: DCSupply | None = None
    temperature: object | None = None       # TemperatureSensor, or None when sampled with Vmon
    temp_from_extra: int | None = None      # index into AnalogLoad.last_extra
    temp_volts_per_c: float = 0.010
    temp_offset_c: float = 0.0
    logger: object | None = None            # ScpiLink to the independent logger
    control: object | None = None           # ScpiLink to the emulator's control endpoint

    def close(self) -> None:
        for x in (self.load, self.supply, self.temperature):
            close = getattr(x, 'close', None)
            if close is not None:
                try:
                    close()
                except Exception:  # noqa: BLE001
                    pass
        for link in (self.logger, self.control):
            if link is not None:
                link.transport.close()


def _emulator_state(blob: str) -> dict:
    """The emulator's EMUL:STATE blob (base64 of zlib-compressed JSON, emulator/frontends.py)."""
    import base64
    import json
    import zlib
    try:
        return json.loads(zlib.decompress(base64.b64decode(blob, validate=True)))
    except Exception as exc:  # noqa: BLE001
        raise ValueError(f'not an emulator state blob ({exc.__class__.__name__}: {exc})') from exc


TEMP_MEDIAN_WINDOW = 7


@dataclass
class CoreSettings:
    io_period_s: float = 0.001
    median_window: int = 15
    watchdog_periods: int = 50
    min_test_current_a: float = 0.0
    max_test_current_a: float = 3.0
    slew_a_per_s: float = 1000.0
    quantum_a: float = 0.0
    load_upper_limit_a: float | None = None
    load_limits: LoadLimits = field(default_factory=LoadLimits)
    supply_limits: SupplyLimits | None = None
    voltage_limits: VoltageLimits = field(default_factory=VoltageLimits)
    trip_c: float = 45.0
    warn_c: float = 40.0
    temp_debounce: int = 3
    temp_every_n: int = 10
    current_gain_tol: float = 0.045
    current_abs_tol_a: float = 0.05
    current_debounce: int = 50
    stuck_periods: int = 200
    lockstep: bool = False
    first_command_timeout_s: float = 30.0

    @classmethod
    def from_bench(cls, bench, lockstep: bool = False,
                   io_period_s: float | None = None) -> 'CoreSettings':
        """``io_period_s``: the trial's I/O period when known (the bench file's otherwise); the
        watchdog counts periods of it."""
        c, lim, t = bench.command, bench.limits, bench.temperature
        supply_a = bench.supply.current_a if bench.supply else 0.0
        upper = c.load_upper_limit_a or seed_upper_limit(supply_a)
        ld = bench.load
        period = io_period_s or bench.io_period_s
        wd = bench.watchdog_periods
        if lockstep:
            # lockstep runs in sim time: the sim may legitimately pause in wall time (a snapshot,
            # a slow step); the watchdog then only catches a sim that is gone (2 s of wall time)
            wd = max(wd, int(round(LOCKSTEP_WATCHDOG_S / period)))
        return cls(
            io_period_s=period, median_window=bench.median_window,
            watchdog_periods=wd,
            min_test_current_a=c.min_test_current_a, max_test_current_a=c.max_test_current_a,
            slew_a_per_s=c.slew_a_per_s, quantum_a=c.quantum_a, load_upper_limit_a=upper,
            load_limits=LoadLimits(current_range_a=ld.range_a or upper,
                                   current_protection_a=ld.protection_a,
                                   undervoltage_v=ld.undervoltage_v, overvoltage_v=ld.overvoltage_v),
            supply_limits=(SupplyLimits(bench.supply.voltage_v, bench.supply.current_a,
                                        bench.supply.ovp_v) if bench.supply else None),
            voltage_limits=VoltageLimits(lim.fault_low_v, lim.warn_low_v, lim.warn_high_v,
                                         lim.fault_high_v, lim.debounce),
            trip_c=t.trip_c, warn_c=t.warn_c, temp_debounce=t.debounce,
            temp_every_n=t.every_n_periods, current_gain_tol=lim.current_gain_tol,
            current_abs_tol_a=lim.current_abs_tol_a, current_debounce=lim.current_debounce,
            stuck_periods=lim.stuck_periods, lockstep=lockstep)


class BridgeCore:
    def __init__(self, settings: CoreSettings, scaling: PackScaling, inst: Instruments, *,
                 clock_ns=time.monotonic_ns):
        self.s = settings
        self.scaling = scaling
        self.inst = inst
        self.clock_ns = clock_ns
        self.lock = threading.RLock()
        self.state = 'unconfigured'
        self.trip: Trip | None = None
        self.events: list[str] = []
        self.idn: dict[str, str] = {}
        self.readback: dict[str, dict] = {}
        self.period_ns = int(round(settings.io_period_s * 1e9))
        self.supply_current_a = settings.supply_limits.current_a if settings.supply_limits else 0.0
        self._build_chain()
        self.n_steps = 0
        self.n_errors = 0
        self.last: BridgeSample | None = None
        self.temperature_c = math.nan
        self._last_stamp: int | None = None
        self.logger_count = 0
        self._first_deadline_ns = 0
        self.has_temperature = inst.temperature is not None or inst.temp_from_extra is not None

    def _build_chain(self) -> None:
        s = self.s
        upper = s.load_upper_limit_a or seed_upper_limit(self.supply_current_a)
        self.command = CommandPath(min_a=s.min_test_current_a, max_a=s.max_test_current_a,
                                   slew_a_per_s=s.slew_a_per_s,
                                   supply_offset_a=self.supply_current_a,
                                   load_upper_limit_a=upper, quantum_a=s.quantum_a)
        self.median = RunningMedian(s.median_window)
        # the LM35 shares the voltage channel's ADC and its spikes (+/-0.5 V is +/-50 C): a short
        # median removes bursts of up to 3 samples before the trip and the published value see it
        self.temp_median = RunningMedian(TEMP_MEDIAN_WINDOW)
        self.thermal = ThermalTrip(s.trip_c, s.warn_c, s.temp_debounce)
        self.vlimits = VoltageLimits(s.voltage_limits.fault_low_v, s.voltage_limits.warn_low_v,
                                     s.voltage_limits.warn_high_v, s.voltage_limits.fault_high_v,
                                     s.voltage_limits.debounce)
        self.plaus = Plausibility(s.current_gain_tol, s.current_abs_tol_a + s.quantum_a,
                                  s.current_debounce, s.stuck_periods)
        self.watchdog = CommandWatchdog(s.watchdog_periods, self.period_ns)

    # ------------------------------------------------------------------ lifecycle
    def configure(self) -> None:
        """Open/identify the instruments, drive them to zero, write and read back the limits."""
        with self.lock:
            self.trip = None
            self._build_chain()
            try:
                load, sup = self.inst.load, self.inst.supply
                self.idn['load'] = load.identify()
                if sup is not None:
                    self.idn['supply'] = sup.identify()
                    sup.safe_state()           # it may still be on from a crash
                self.readback['load'] = load.configure(self.s.load_limits).values
                if sup is not None:
                    self.readback['supply'] = sup.configure(self.s.supply_limits).values
                t = 25.0
                for _ in range(TEMP_MEDIAN_WINDOW if self.has_temperature else 0):
                    t = self._read_temperature(force=True)
                if not (-20.0 < t < self.s.trip_c):
                    raise InstrumentError(f'temperature sensor reads {t:.2f} C: not plausible or '
                                          f'already at the {self.s.trip_c:g} C trip')
            except InstrumentError as exc:
                problems = self.safe_state()
                self.state = 'unconfigured'
                self._event(f'configure failed: {exc}' + (f' (safe state: {problems})'
                                                           if problems else ''))
                raise
            self.state = 'inactive'
            self._event('configured: ' + ', '.join(f'{k}={v!r}' for k, v in self.idn.items()))

    def activate(self) -> None:
        with self.lock:
            if self.state != 'inactive':
                raise RuntimeError(f'activate from state {self.state!r}')
            try:
                # test-pack current 0: the load takes exactly what the supply will give
                self.inst.load.set_current(self.command.load_command(0.0))
                self.inst.load.set_input(True)
                if not self.inst.load.input_state():
                    raise InstrumentError(f'{self.inst.load.name}: input did not turn on')
                if self.inst.supply is not None:
                    self.inst.supply.set_output(True)
                    if not self.inst.supply.output_state():
                        raise InstrumentError('supply: output did not turn on')
            except InstrumentError as exc:
                problems = self.safe_state()
                self._event(f'activate failed: {exc}; safe state problems: {problems}')
                raise
            self.command.reset(0.0)
            self.median.reset()
            self.plaus.reset()
            # the watchdog runs from the first command; until then a longer start timeout
            self.watchdog.last_ns = None
            self.watchdog.expired = False
            self._first_deadline_ns = self.clock_ns() + int(self.s.first_command_timeout_s * 1e9)
            self._last_stamp = None
            self.state = 'active'
            self._event('active: load input on')

    def deactivate(self) -> list[str]:
        with self.lock:
            problems = self.safe_state()
            if self.state == 'active':
                self.state = 'inactive'
            self._event('deactivated: safe state' + (f' ({problems})' if problems else ''))
            return problems

    def shutdown(self) -> list[str]:
        with self.lock:
            problems = self.safe_state()
            self.state = 'finalized'
            self.inst.close()
            self._event('shut down: safe state' + (f' ({problems})' if problems else ''))
            return problems

    def safe_state(self) -> list[str]:
        """Supply off, then load current 0 and input off. Never raises."""
        problems: list[str] = []
        with self.lock:
            if self.inst.supply is not None:
                try:
                    problems += [f'supply: {p}' for p in self.inst.supply.safe_state()]
                except Exception as exc:  # noqa: BLE001
                    problems.append(f'supply: {exc}')
            try:
                problems += [f'load: {p}' for p in self.inst.load.safe_state()]
            except Exception as exc:  # noqa: BLE001
                problems.append(f'load: {exc}')
        return problems

    # ------------------------------------------------------------------ the loop
    def _event(self, text: str) -> None:
        self.events.append(text)
        if len(self.events) > 1000:
            del self.events[:100]

    def _trip(self, health: int, reason: str) -> Trip:
        problems = self.safe_state()
        self.trip = Trip(health, reason, self.clock_ns(), problems)
        self.state = 'tripped'
        self._event(f'TRIP {self.trip.name}: {reason}' +
                    (f'; safe state problems: {problems}' if problems else '; safe state reached'))
        return self.trip

    def _read_temperature(self, force: bool = False) -> float:
        inst = self.inst
        if inst.temp_from_extra is not None and not force:
            extra = getattr(inst.load, 'last_extra', ())
            if len(extra) > inst.temp_from_extra:
                v = extra[inst.temp_from_extra]
                self.temperature_c = self.temp_median.update(v / inst.temp_volts_per_c
                                                             + inst.temp_offset_c)
            return self.temperature_c
        if inst.temperature is not None:
            if force or self.n_steps % self.s.temp_every_n == 0:
                self.temperature_c = self.temp_median.update(inst.temperature.read_c())
        elif inst.temp_from_extra is not None:   # force: sample it once through the load
            inst.load.measure()
            return self._read_temperature(False)
        return self.temperature_c

    def _idle(self, stamp_ns: int, demand_a: float) -> BridgeSample:
        health = self.trip.health if self.trip else GOOD
        v = self.last.v_filt if self.last else math.nan
        return BridgeSample(stamp_ns, demand_a, 0.0, 0.0, math.nan, math.nan, 0.0, v,
                            self.scaling.sim_voltage(v), 0.0, self.temperature_c, health, False)

    def step(self, stamp_ns: int, demand_a: float) -> BridgeSample:
        """Answer one demand (sim pack current, + discharge) for the period starting at stamp."""
        now = self.clock_ns()
        with self.lock:
            self.watchdog.feed(now)
            if self.state != 'active':
                return self._idle(stamp_ns, demand_a)
            if self._last_stamp is not None and stamp_ns > self._last_stamp:
                dt = (stamp_ns - self._last_stamp) * 1e-9
            else:
                dt = self.s.io_period_s
            self._last_stamp = stamp_ns
            test_a = self.command.test_current(self.scaling.test_current(demand_a), dt)
            load_a = self.command.load_command(test_a)
            try:
                if self.s.lockstep and self.inst.control is not None:
                    t_s = stamp_ns * 1e-9
                    got = self.inst.control.query_float(f'EMUL:TIME {t_s!r};:EMUL:TIME?')
                    if got != t_s:
                        raise InstrumentError(f'emulator time {got!r} s does not follow the sim '
                                              f'time {t_s!r} s (lockstep)')
                m = self.inst.load.set_and_measure(load_a)
                temp = self._read_temperature()
            except InstrumentError as exc:
                self.n_errors += 1
                self._trip(UNSPEC_FAILURE, f'{self.inst.load.name}: {exc}')
                return self._idle(stamp_ns, demand_a)
            self.n_steps += 1
            v_raw, i_load = m.voltage_v, m.current_a
            i_test = (i_load - self.supply_current_a) if not math.isnan(i_load) else test_a
            v_filt = self.median.update(v_raw)
            reason = ''
            health = GOOD
            if self.has_temperature and self.thermal.update(temp):
                health, reason = OVERHEAT, self.thermal.reason
            else:
                kind, why = self.vlimits.update(v_raw)
                if kind:
                    health, reason = (OVERVOLTAGE if kind == 'over' else DEAD), why
                else:
                    why = self.plaus.update(load_a, v_raw, i_load)
                    if why:
                        health, reason = UNSPEC_FAILURE, why
            load_on = True
            if reason:
                self._trip(health, reason)
                load_on = False
            sample = BridgeSample(stamp_ns, demand_a, test_a, load_a, v_raw, i_load, i_test,
                                  v_filt, self.scaling.sim_voltage(v_filt),
                                  self.scaling.sim_current(i_test), temp, health, load_on)
            self.last = sample
            return sample

    # ------------------------------------------------------------------ state (snapshots)
    def settings_fingerprint(self) -> str:
        """What a saved state must have been taken with: the chain's settings and the scaling
        (not the watchdog or start timeouts, which do not change any reply)."""
        import hashlib
        import json
        from dataclasses import asdict
        d = asdict(self.s)
        for k in ('watchdog_periods', 'first_command_timeout_s'):
            d.pop(k, None)
        d['scaling'] = asdict(self.scaling)
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()

    def get_state(self) -> dict:
        """Everything a later reply depends on, as JSON-able data: the command path (slew
        limiter), the median window, every protection's debounce counters, the last stamp and
        sample, the counters, and the emulator's own state over its control link (lockstep).
        Only an active, untripped bridge has a state worth continuing from."""
        from dataclasses import asdict
        with self.lock:
            if self.state != 'active' or self.trip is not None:
                raise RuntimeError(f'the bridge is {self.state}'
                                   + (f' (TRIP {self.trip.name}: {self.trip.reason})' if self.trip
                                      else '') + ': no state to continue from')
            emulator = None
            if self.inst.control is not None:
                try:
                    blob = self.inst.control.query('EMUL:STATE?').strip().strip('"')
                    _emulator_state(blob)   # a readable state, or the error names it
                except Exception as exc:  # noqa: BLE001 - InstrumentError or a bad blob
                    raise RuntimeError(f'emulator state: {exc}') from exc
                emulator = blob
            return {
                'version': 1,
                'fingerprint': self.settings_fingerprint(),
                'lockstep': self.s.lockstep,
                'command': self.command.get_state(),
                'median': self.median.get_state(),
                'temp_median': self.temp_median.get_state(),
                'thermal': self.thermal.get_state(),
                'vlimits': self.vlimits.get_state(),
                'plausibility': self.plaus.get_state(),
                'last_stamp': self._last_stamp,
                'last': None if self.last is None else asdict(self.last),
                'temperature_c': self.temperature_c,
                'supply_current_a': self.supply_current_a,
                'n_steps': self.n_steps, 'n_errors': self.n_errors,
                'logger_count': self.logger_count,
                'emulator': emulator,
            }

    def set_state(self, st: dict) -> None:
        """Continue from :meth:`get_state`'s data; call right after :meth:`activate` (before the
        first demand). The emulator is restored first (its time jumps to the saved time)."""
        with self.lock:
            if st.get('version') != 1:
                raise ValueError(f'unknown bridge state version {st.get("version")!r}')
            if self.state != 'active':
                raise RuntimeError(f'restore needs an active bridge, not {self.state!r}')
            if st['fingerprint'] != self.settings_fingerprint():
                raise ValueError('the saved bridge state was taken with other bridge settings '
                                 '(bench, limits, filter or pack scaling differ)')
            if bool(st['lockstep']) != self.s.lockstep:
                raise ValueError(f'the saved bridge state is {"" if st["lockstep"] else "not "}'
                                 f'lockstep, this bridge is {"" if self.s.lockstep else "not "}')
            if st['emulator'] is not None:
                if self.inst.control is None:
                    raise ValueError('the saved state holds an emulator state but this bridge has '
                                     'no emulator control link (emulator_control, lockstep)')
                want = _emulator_state(st['emulator'])['t_s']
                self.inst.control.drain_errors()
                got = self.inst.control.query_float(f'EMUL:STATE "{st["emulator"]}";:EMUL:TIME?')
                errs = self.inst.control.drain_errors()
                if errs or got != want:
                    raise InstrumentError(f'emulator did not take the saved state (time {got!r} s, '
                                          f'saved {want!r} s; errors {errs})')
            elif self.inst.control is not None:
                raise ValueError('the saved state has no emulator state but this bridge runs on '
                                 'an emulator: its time and pack would not match')
            self.command.set_state(st['command'])
            self.median.set_state(st['median'])
            self.temp_median.set_state(st.get('temp_median', []))
            self.thermal.set_state(st['thermal'])
            self.vlimits.set_state(st['vlimits'])
            self.plaus.set_state(st['plausibility'])
            self._last_stamp = None if st['last_stamp'] is None else int(st['last_stamp'])
            self.last = None if st['last'] is None else BridgeSample(**st['last'])
            self.temperature_c = float(st['temperature_c'])
            self.supply_current_a = float(st['supply_current_a'])
            self.n_steps, self.n_errors = int(st['n_steps']), int(st['n_errors'])
            self.logger_count = int(st['logger_count'])
            self._event(f'restored: continuing after the demand at {self._last_stamp} ns')

    def check_watchdog(self) -> Trip | None:
        """Call every I/O period (a timer): trips when no command came for N periods."""
        now = self.clock_ns()
        with self.lock:
            if self.state != 'active':
                return None
            if self.watchdog.check(now):
                return self._trip(WATCHDOG, f'no command for {self.watchdog.periods} I/O periods '
                                            f'({self.watchdog.timeout_ns / 1e6:g} ms)')
            if self.watchdog.last_ns is None and now > self._first_deadline_ns:
                return self._trip(WATCHDOG, f'no first command within '
                                            f'{self.s.first_command_timeout_s:g} s of activation')
        return None

    def poll_health(self) -> Trip | None:
        """Low-rate check (about 2 Hz): the load input still on, the error queues empty."""
        with self.lock:
            if self.state != 'active':
                return None
            try:
                if not self.inst.load.input_state():
                    errs = self.inst.load.drain_errors()
                    return self._trip(UNSPEC_FAILURE, f'{self.inst.load.name}: input turned off '
                                                      f'by the instrument (protection?) {errs}')
                errs = self.inst.load.drain_errors()
                if errs:
                    return self._trip(UNSPEC_FAILURE, f'{self.inst.load.name}: reported {errs}')
                if self.inst.supply is not None:
                    if not self.inst.supply.output_state():
                        return self._trip(UNSPEC_FAILURE, 'supply: output turned off by the '
                                                          'instrument (OVP?)')
                    self.supply_current_a = self.inst.supply.measure().current_a
            except InstrumentError as exc:
                self.n_errors += 1
                return self._trip(UNSPEC_FAILURE, f'health poll: {exc}')
        return None

    def read_logger(self) -> list[tuple[float, float, float, float]]:
        """New samples of the independent logger: (t_s, V, I, T)."""
        link = self.inst.logger
        if link is None:
            return []
        with self.lock:
            try:
                count = int(link.query_float('LOG:COUN?'))
                new = min(count - self.logger_count, 100)
                self.logger_count = count
                if new <= 0:
                    return []
                vals = link.query_floats(f'LOG:DATA? {new}', 4 * new)
            except InstrumentError as exc:
                self._event(f'logger: {exc}')
                return []
        return [tuple(vals[k:k + 4]) for k in range(0, len(vals), 4)]

    def diagnostics(self) -> list[dict]:
        level = 0 if self.trip is None and self.state in ('active', 'inactive') else 2
        if self.trip is None and (self.thermal.warning or self.vlimits.warning):
            level = 1
        c = self.command.counters
        values = {
            'state': self.state, 'steps': str(self.n_steps), 'errors': str(self.n_errors),
            'temperature_c': f'{self.temperature_c:.2f}',
            'thermal_warning': str(self.thermal.warning), 'voltage_warning': self.vlimits.warning,
            'clamped_low': str(c.low), 'clamped_high': str(c.high), 'slew_limited': str(c.slew),
            'nonfinite_demands': str(c.nonfinite), 'load_range_clamped': str(c.load_range),
            'supply_current_a': f'{self.supply_current_a:.4f}',
        }
        for k, v in self.idn.items():
            values[f'{k}_idn'] = v
        for k, d in self.readback.items():
            for kk, vv in d.items():
                values[f'{k}_{kk}'] = f'{vv:g}'
        msg = (f'TRIP {self.trip.name}: {self.trip.reason}' if self.trip
               else f'{self.state}')
        return [{'level': level, 'name': 'hail_bridge: instruments', 'message': msg,
                 'values': values}]
