"""The instrument session: the bridge's instruments over a configuration, with no safety logic.

Configure (identify, limits written and read back), activate, each period's ``write`` (the
load command; in lockstep the emulator's time first) and ``read`` (the readback and the
temperature sample), the safe-state sequence with read-back, the health poll, the independent
logger and the instrument-side part of a snapshot (counters, the emulator's state). Everything
here talks to the drivers through :mod:`hail_hw_bridge.interfaces`; errors are raised as
:class:`~hail_hw_bridge.errors.InstrumentError` for the core to judge.

The safe state is confirmed only by what the instruments read back (the load's input off, its
setpoint 0 and its measured current within ``current_abs_tol_a`` of 0; the supply's output off
and its current likewise). A step that fails (a lost link) is retried for ``reconnect_s``: the
supply's and the load's links are opened again and the whole sequence repeated; what it ends with
is a :class:`SafeStateReport`, confirmed or not, naming what failed.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

from ..errors import ConfigurationError, InstrumentError
from ..interfaces import (DCLoad, DCSupply, EmulatorControl, IndependentLogger, Measurement,
                          TemperatureSensor)
from .settings import CoreSettings


@dataclass
class Instruments:
    load: DCLoad
    supply: DCSupply | None = None
    temperature: TemperatureSensor | None = None   # None when sampled with Vmon, or no sensor
    temp_from_extra: int | None = None      # index into AnalogLoad.last_extra
    temp_volts_per_c: float = 0.010
    temp_offset_c: float = 0.0
    logger: IndependentLogger | None = None
    control: EmulatorControl | None = None  # the emulator's control endpoint (lockstep)

    def close(self) -> None:
        for x in (self.load, self.supply, self.temperature, self.logger, self.control):
            close = getattr(x, 'close', None)
            if close is not None:
                try:
                    close()
                except Exception:  # noqa: BLE001
                    pass


RETRY_INTERVAL_S = 0.25   # between reconnect attempts within the reconnect window


@dataclass
class SafeStateReport:
    """The outcome of one safe-state request: confirmed by read-back, or what failed."""

    confirmed: bool
    problems: list[str]            # the last attempt's (empty when confirmed)
    readings: dict[str, object]    # what was read back: '<instrument> <key>' (key as the
    #                                driver's safe_readings: input, setpoint_a, current_a, ...)
    attempts: int = 1
    reconnects: int = 0            # links opened again
    elapsed_s: float = 0.0
    sequence: int = 0              # counts the bridge's safe-state requests and retries
    retries: int = 0               # background retries after an unconfirmed one
    # the link recovery before the safe-state writes, per instrument: what was done, and
    # 'confirmed' or 'NOT confirmed: ...' (the last attempt's)
    link: dict[str, str] = field(default_factory=dict)

    @property
    def message(self) -> str:
        parts = []
        if self.attempts > 1:
            parts.append(f'{self.attempts} attempts, {self.reconnects} reconnects over '
                         f'{self.elapsed_s:.1f} s')
        if self.retries:
            parts.append(f'retry {self.retries}')
        how = f' ({", ".join(parts)})' if parts else ''
        if self.confirmed:
            said = ', '.join(_said(k, v) for k, v in self.readings.items())
            return f'safe state confirmed: {said or "nothing to read back"} (read back){how}'
        return 'safe state NOT confirmed: ' + '; '.join(self.problems) + how

    def to_dict(self) -> dict:
        return {'confirmed': self.confirmed, 'message': self.message, 'problems': self.problems,
                'readings': self.readings, 'attempts': self.attempts,
                'reconnects': self.reconnects, 'elapsed_s': round(self.elapsed_s, 3),
                'sequence': self.sequence, 'retries': self.retries, 'link': self.link}


def _said(key: str, value) -> str:
    """'load setpoint_a', 0.0 -> 'load setpoint 0.0000 A' (the unit from the key's suffix)."""
    for suffix, unit in (('_a', 'A'), ('_v', 'V')):
        if key.endswith(suffix) and isinstance(value, float):
            return f'{key.removesuffix(suffix)} {value:.4f} {unit}'
    return f'{key} {value}'


SUPPLY_SAMPLE_NS = 500_000_000   # the supply's current is sampled every 0.5 s of sim time


OPEN_CIRCUIT_READINGS = 5


class InstrumentSession:
    def __init__(self, inst: Instruments, settings: CoreSettings):
        self.inst = inst
        self.s = settings
        self.idn: dict[str, str] = {}
        self.readback: dict[str, dict] = {}
        # the backstops each instrument does not have or cannot read back: key -> why
        self.unavailable: dict[str, dict[str, str]] = {}
        # the supply's output current: its CC setting until measured, then measured in the demand
        # path every SUPPLY_SAMPLE_NS of sim time (:meth:`sample_supply`)
        self.supply_setting_a = settings.supply_limits.current_a if settings.supply_limits else 0.0
        self.supply_current_a = self.supply_setting_a
        self.supply_sample_k = -1     # the SUPPLY_SAMPLE_NS slot of sim time last sampled in
        self.n_steps = 0
        self.n_errors = 0
        self.logger_count = 0
        self.logger_lock = threading.Lock()   # the logger is read off the demand loop's lock
        self.has_temperature = inst.temperature is not None or inst.temp_from_extra is not None

    @property
    def load_name(self) -> str:
        return self.inst.load.name

    # ------------------------------------------------------------------ lifecycle
    def configure(self) -> None:
        """Identify the instruments, the supply off first (it may still be on from a crash),
        then write and read back the limits."""
        load, sup = self.inst.load, self.inst.supply
        self.supply_current_a, self.supply_sample_k = self.supply_setting_a, -1   # a new session
        self.idn['load'] = load.identify()
        if sup is not None:
            self.idn['supply'] = sup.identify()
            sup.safe_state()
        for name, x, limits in (('load', load, self.s.load_limits),
                                ('supply', sup, self.s.supply_limits)):
            if x is None:
                continue
            back = x.configure(limits)
            self.readback[name] = back.values
            self.unavailable[name] = dict(getattr(back, 'unavailable', {}))

    def activate(self, load_a: float) -> list[float]:
        """The load's input on at 0 A and measured (the zero-current probe), then at ``load_a``,
        then the supply's output; each confirmed. Returns the pack's voltage read
        OPEN_CIRCUIT_READINGS times at 0 A: nothing flows yet, so these are the test pack at open
        circuit (their median: what a trial's sim pack can start from, the trial key
        initial_soc_from).

        The probe (#14): a function left set that the driver has no command to read back (the
        DL3000's front-panel short, a test mode a manual does not name) sinks at a 0 A set point;
        one measurement sees it, the input goes off again and activation is refused. A load that
        does not measure its current (NaN) cannot be probed."""
        load, sup = self.inst.load, self.inst.supply
        load.set_current(0.0)
        load.set_input(True)
        if not load.input_state():
            raise InstrumentError(f'{load.name}: input did not turn on')
        at_zero = [load.measure().voltage_v for _ in range(OPEN_CIRCUIT_READINGS)]
        probe_a = load.measured_current_a()
        if probe_a == probe_a and abs(probe_a) > self.s.current_abs_tol_a:
            load.set_input(False)
            raise ConfigurationError(
                f'{load.name}: with its input on at a 0 A set point it sinks {probe_a:.3f} A (more '
                f'than {self.s.current_abs_tol_a:g} A): a function left set that the driver cannot '
                f'read back (a front-panel short, a list or test mode); input off, activation '
                f'refused: clear it on the instrument')
        load.set_current(load_a)
        if sup is not None:
            sup.set_output(True)
            if not sup.output_state():
                raise InstrumentError('supply: output did not turn on')
        return at_zero

    def safe_state(self, window_s: float | None = None,
                   reconnect_first: bool = False) -> SafeStateReport:
        """Supply off, then load current 0 and input off, each read back; while that fails,
        reopen every link and repeat, for ``window_s`` (default ``reconnect_s``; 0: one
        attempt). Never raises."""
        window = self.s.reconnect_s if window_s is None else window_s
        t0 = time.monotonic()
        attempts = reconnects = 0
        while True:
            failed: dict[str, str] = {}
            if reconnect_first or attempts:
                failed = self.reconnect()
                reconnects += 1
            attempts += 1
            problems, readings, link = self._safe_once(skip=failed)
            left = window - (time.monotonic() - t0)
            if not problems or left <= 0:
                break
            time.sleep(min(RETRY_INTERVAL_S, left))
        return SafeStateReport(not problems, problems, readings, attempts, reconnects,
                               time.monotonic() - t0, link=link)

    def _safe_once(self, skip: dict[str, str]) -> tuple[list[str], dict, dict[str, str]]:
        """One pass; ``skip``: instruments whose link did not reopen (their problem is that).
        Each instrument's link is cleared and confirmed first (a late reply to a timed-out
        query must not be read as the answer to a read-back); a clear that does not confirm is
        a problem, the safe-state writes are still sent."""
        problems: list[str] = []
        readings: dict[str, object] = {}
        link: dict[str, str] = {}
        tol = self.s.current_abs_tol_a
        for name, x, switch in (('supply', self.inst.supply, 'output'),
                                ('load', self.inst.load, 'input')):
            if x is None:
                continue
            if name in skip:
                problems.append(f'{name}: {skip[name]}')
                link[name] = f'NOT confirmed: {skip[name]}'
                continue
            try:
                cleared = [str(p) for p in (x.clear_link() or [])]
            except Exception as exc:  # noqa: BLE001 - a driver that broke its promise
                cleared = [f'clear: {exc.__class__.__name__}: {exc}']
            done = getattr(x, 'link_cleared', '')
            done = done if isinstance(done, str) else ''
            link[name] = (('NOT confirmed: ' + '; '.join(cleared)) if cleared
                          else 'confirmed') + (f' ({done})' if done else '')
            problems += [f'{name}: link {p}' for p in cleared]
            try:
                own = x.safe_state()
            except Exception as exc:  # noqa: BLE001 - a driver that broke its promise
                own = [f'{exc.__class__.__name__}: {exc}']
            problems += [f'{name}: {p}' for p in own]
            got = getattr(x, 'safe_readings', None)
            got = dict(got) if isinstance(got, dict) and not own else {}
            for k, v in got.items():
                readings[f'{name} {k}'] = v
            i = got.get('current_a')
            if i is not None and abs(i) > tol:
                problems.append(f'{name}: {i:.4f} A measured with the {switch} off '
                                f'(more than {tol:g} A)')
        return problems, readings, link

    def reconnect(self) -> dict[str, str]:
        """Open the links of the supply and the load again; returns those that did not open:
        instrument -> why."""
        failed = {}
        for name, x in (('supply', self.inst.supply), ('load', self.inst.load)):
            if x is None:
                continue
            try:
                x.reopen()
            except Exception as exc:  # noqa: BLE001 - LinkError, or a transport's own error
                failed[name] = f'reconnect: {exc}'
        return failed

    def close(self) -> None:
        self.inst.close()

    # ------------------------------------------------------------------ each period
    def write(self, stamp_ns: int, load_a: float) -> None:
        """The period's load command; in lockstep the emulator's time moves to the stamp first."""
        control = self.inst.control
        if self.s.lockstep and control is not None:
            t_s = stamp_ns * 1e-9
            got = control.set_time(t_s)
            if got != t_s:
                raise InstrumentError(f'emulator time {got!r} s does not follow the sim '
                                      f'time {t_s!r} s (lockstep)')
        self.inst.load.write(load_a)

    def read(self) -> tuple[Measurement, float | None]:
        """The period's readback and raw temperature sample (None: none this period)."""
        m = self.inst.load.read()
        t = self.read_temperature()
        self.n_steps += 1
        return m, t

    def sample_supply(self, stamp_ns: int) -> None:
        """The supply's output current, measured once in each SUPPLY_SAMPLE_NS of sim time (the
        first exchange of the slot). The pack current is the load's minus the supply's, and a
        supply near its set voltage (CV, drooping) gives less than its CC setting: at the top of a
        charge, what reaches the pack is what the supply's measured current says. On sim time so
        a lockstep run (hundreds of times faster than the wall) samples it as often as a realtime
        one, and a resumed run on the same slots as the run it continues."""
        sup = self.inst.supply
        k = stamp_ns // SUPPLY_SAMPLE_NS
        if sup is None or k == self.supply_sample_k:
            return
        try:
            self.supply_current_a = sup.measure().current_a
        except InstrumentError as exc:
            raise exc.naming('supply') from exc
        self.supply_sample_k = k

    @property
    def plays_blocks(self) -> bool:
        return bool(getattr(self.inst.load, 'buffered', False)) and not self.s.lockstep

    def play_block(self, load_a: list[float], dt_s: float) -> list[tuple[Measurement, float | None]]:
        """Block-streamed realtime on a buffered load: the set points as one hardware-timed
        output, a reading (and raw temperature) a sample."""
        out = []
        for m in self.inst.load.play_block(load_a, dt_s):
            out.append((m, self.read_temperature()))
            self.n_steps += 1
        return out

    def read_temperature(self, force: bool = False) -> float | None:
        """A new raw temperature (C): with the load's readback (the LM35 on the Vmon DAQ), or
        from the sensor every ``temp_every_n`` periods; ``force``: sample it now."""
        inst = self.inst
        if inst.temp_from_extra is not None and not force:
            extra = getattr(inst.load, 'last_extra', ())
            if len(extra) > inst.temp_from_extra:
                return extra[inst.temp_from_extra] / inst.temp_volts_per_c + inst.temp_offset_c
            return None
        if inst.temperature is not None:
            if force or self.n_steps % self.s.temp_every_n == 0:
                return inst.temperature.read_c()
            return None
        if inst.temp_from_extra is not None:   # force: sample it once through the load
            inst.load.measure()
            return self.read_temperature(False)
        return None

    # ------------------------------------------------------------------ low rate
    def poll(self) -> str | None:
        """The load input still on, the error queues empty, the supply still on: the reason it
        is not, or None."""
        load, sup = self.inst.load, self.inst.supply
        try:
            if not load.input_state():
                errs = load.drain_errors()
                return f'{load.name}: input turned off by the instrument (protection?) {errs}'
            errs = load.drain_errors()
        except InstrumentError as exc:  # named: which instrument's link failed
            raise exc.naming(load.name) from exc
        if errs:
            return f'{load.name}: reported {errs}'
        if sup is not None:
            try:
                if not sup.output_state():
                    return 'supply: output turned off by the instrument (OVP?)'
            except InstrumentError as exc:
                raise exc.naming('supply') from exc
        return None

    def read_logger(self) -> list[tuple[float, float, float, float]]:
        """New samples of the independent logger (at most 100): (t_s, V, I, T)."""
        logger = self.inst.logger
        if logger is None:
            return []
        with self.logger_lock:
            count = logger.count()
            new = min(count - self.logger_count, 100)
            if new <= 0:
                self.logger_count = count
                return []
            rows = logger.latest(new)
            self.logger_count = count
            return rows

    def logger_clock_offset(self, clock_ns) -> float:
        """The logger's clock minus ``clock_ns``'s (s), from one ``clock_s`` query bracketed by
        ``clock_ns`` (within half the query's round trip)."""
        with self.logger_lock:
            m0 = clock_ns()
            t = self.inst.logger.clock_s()
            m1 = clock_ns()
        return t - (m0 + m1) * 0.5e-9

    def reconnect_logger(self) -> None:
        """Reopen the logger's link (after a fault: a late reply must not be taken for the next
        one's). Raises InstrumentError if it cannot."""
        logger = self.inst.logger
        link = getattr(logger, 'link', None)
        if link is not None:
            with self.logger_lock:
                link.transport.reopen()

    # ------------------------------------------------------------------ state (snapshots)
    def get_state(self) -> dict:
        emulator = None
        if self.inst.control is not None:
            try:
                emulator = self.inst.control.get_state()
            except Exception as exc:  # noqa: BLE001 - InstrumentError or a bad blob
                raise RuntimeError(f'emulator state: {exc}') from exc
        return {'supply_current_a': self.supply_current_a, 'supply_sample_k': self.supply_sample_k,
                'n_steps': self.n_steps,
                'n_errors': self.n_errors, 'logger_count': self.logger_count,
                'emulator': emulator}

    def restore_emulator(self, blob: str | None) -> None:
        """The emulator first, from a saved state (its time jumps to the saved time)."""
        control = self.inst.control
        if blob is not None:
            if control is None:
                raise ValueError('the saved state holds an emulator state but this bridge has '
                                 'no emulator control link (emulator_control, lockstep)')
            control.set_state(blob)
        elif control is not None:
            raise ValueError('the saved state has no emulator state but this bridge runs on '
                             'an emulator: its time and pack would not match')

    def set_state(self, st: dict) -> None:
        self.supply_current_a = float(st['supply_current_a'])
        self.supply_sample_k = int(st.get('supply_sample_k', -1))
        self.n_steps, self.n_errors = int(st['n_steps']), int(st['n_errors'])
        self.logger_count = int(st['logger_count'])
