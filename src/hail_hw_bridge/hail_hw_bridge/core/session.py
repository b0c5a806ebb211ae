"""The instrument session: the bridge's instruments over a configuration, with no safety logic.

Configure (identify, limits written and read back), activate, each period's ``write`` (the
load command; in lockstep the emulator's time first) and ``read`` (the readback and the
temperature sample), the safe-state sequence with read-back, the health poll, the independent
logger and the instrument-side part of a snapshot (counters, the emulator's state). Everything
here talks to the drivers through :mod:`hail_hw_bridge.interfaces`; errors are raised as
:class:`~hail_hw_bridge.errors.InstrumentError` for the core to judge.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import InstrumentError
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


class InstrumentSession:
    def __init__(self, inst: Instruments, settings: CoreSettings):
        self.inst = inst
        self.s = settings
        self.idn: dict[str, str] = {}
        self.readback: dict[str, dict] = {}
        self.supply_current_a = settings.supply_limits.current_a if settings.supply_limits else 0.0
        self.n_steps = 0
        self.n_errors = 0
        self.logger_count = 0
        self.has_temperature = inst.temperature is not None or inst.temp_from_extra is not None

    @property
    def load_name(self) -> str:
        return self.inst.load.name

    # ------------------------------------------------------------------ lifecycle
    def configure(self) -> None:
        """Identify the instruments, the supply off first (it may still be on from a crash),
        then write and read back the limits."""
        load, sup = self.inst.load, self.inst.supply
        self.idn['load'] = load.identify()
        if sup is not None:
            self.idn['supply'] = sup.identify()
            sup.safe_state()
        self.readback['load'] = load.configure(self.s.load_limits).values
        if sup is not None:
            self.readback['supply'] = sup.configure(self.s.supply_limits).values

    def activate(self, load_a: float) -> None:
        """The load at ``load_a`` with its input on, then the supply's output; each confirmed."""
        load, sup = self.inst.load, self.inst.supply
        load.set_current(load_a)
        load.set_input(True)
        if not load.input_state():
            raise InstrumentError(f'{load.name}: input did not turn on')
        if sup is not None:
            sup.set_output(True)
            if not sup.output_state():
                raise InstrumentError('supply: output did not turn on')

    def safe_state(self) -> list[str]:
        """Supply off, then load current 0 and input off, each read back. Never raises."""
        problems: list[str] = []
        for name, x in (('supply', self.inst.supply), ('load', self.inst.load)):
            if x is None:
                continue
            try:
                problems += [f'{name}: {p}' for p in x.safe_state()]
            except Exception as exc:  # noqa: BLE001
                problems.append(f'{name}: {exc}')
        return problems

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
        """The load input still on, the error queues empty, the supply still on (and its
        current, the command path's offset, measured): the reason it is not, or None."""
        load, sup = self.inst.load, self.inst.supply
        if not load.input_state():
            errs = load.drain_errors()
            return f'{load.name}: input turned off by the instrument (protection?) {errs}'
        errs = load.drain_errors()
        if errs:
            return f'{load.name}: reported {errs}'
        if sup is not None:
            if not sup.output_state():
                return 'supply: output turned off by the instrument (OVP?)'
            self.supply_current_a = sup.measure().current_a
        return None

    def read_logger(self) -> list[tuple[float, float, float, float]]:
        """New samples of the independent logger (at most 100): (t_s, V, I, T)."""
        logger = self.inst.logger
        if logger is None:
            return []
        count = logger.count()
        new = min(count - self.logger_count, 100)
        self.logger_count = count
        if new <= 0:
            return []
        return logger.latest(new)

    # ------------------------------------------------------------------ state (snapshots)
    def get_state(self) -> dict:
        emulator = None
        if self.inst.control is not None:
            try:
                emulator = self.inst.control.get_state()
            except Exception as exc:  # noqa: BLE001 - InstrumentError or a bad blob
                raise RuntimeError(f'emulator state: {exc}') from exc
        return {'supply_current_a': self.supply_current_a, 'n_steps': self.n_steps,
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
        self.n_steps, self.n_errors = int(st['n_steps']), int(st['n_errors'])
        self.logger_count = int(st['logger_count'])
