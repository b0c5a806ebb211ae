"""SCPI DC loads in constant-current mode, one driver with per-family dialects.

The command strings per family are in :data:`LOAD_DIALECTS` (one entry per family, from which
the emulator's persona is derived too); the driver code is shared, so a TCPIP
SOCKET, GPIB, USB-TMC or serial resource all go through the same path (see
:class:`hail_hw_bridge.transport.VisaTransport`). Commands that are not in the family's
documented table in ``docs/instruments.md`` are ``None`` here and the driver skips them (the
bridge's software limits cover them).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from ..errors import ConfigurationError, InstrumentError
from ..interfaces import DCLoad, LimitReadback, LoadLimits, Measurement
from .scpi import ScpiLink, fmt, safe_call
from .table import Cmd, Registry, Setting, Switch, setup_command


MEAS_VOLT = Cmd('MEAS:VOLT?', 'MEASure[:SCALar]:VOLTage[:DC]')
MEAS_CURR = Cmd('MEAS:CURR?', 'MEASure[:SCALar]:CURRent[:DC]')


@dataclass(frozen=True)
class LoadDialect:
    """One SCPI load family: every command the driver sends, and what the emulator answers.

    ``setup`` lists, in order, what configure sends first: ``'cls'`` (``*CLS``), ``'remote'``
    (:attr:`remote`), ``'select'`` (:attr:`select`, the module/channel). Roles left ``None``
    are skipped by the driver (the bridge's software limits cover them) and not answered by the
    persona. ``also`` are commands only the emulator's persona answers, as (behaviour, node)
    with the behaviours of :mod:`hail_hw_bridge.emulator.frontends`.
    """

    key: str
    family: str
    idn_pattern: str
    emulator_idn: str                 # the emulator persona's *IDN? reply
    cc_mode: Cmd                      # may contain {mode} (Chroma: CCL / CCH by range)
    cc_mode_query: Cmd
    cc_mode_replies: tuple[str, ...]  # accepted replies (upper case)
    current: Setting                  # the CC set point, {a}
    input: Switch
    setup: tuple[str, ...] = ('cls',)
    remote: Cmd | None = None         # out of local control (the persona then needs it)
    select: Setting | None = None     # module / channel selection, {channel}
    meas_volt: Cmd = MEAS_VOLT
    meas_curr: Cmd = MEAS_CURR
    range: Setting | None = None      # {a}; reads back at least the value
    protection: Setting | None = None  # over-current level, {a}
    protection_enable: Cmd | None = None
    undervoltage: Setting | None = None  # {v}  Von / minimum voltage
    overvoltage: Setting | None = None   # {v}
    clear_protection: Cmd | None = None  # clears a latched protection (persona only so far)
    protection_query: Cmd | None = None  # latched protection? (persona only so far)
    analog: Switch | None = None      # external programming input; None: not in this driver
    analog_always_on: bool = False    # the external programming input always sums (6060B)
    error_query: str = 'SYST:ERR?'
    low_range_a: float | None = None  # Chroma: CCL up to this, CCH above
    also: tuple[tuple[str, str], ...] = ()


def _colon(cmd: str) -> str:
    return cmd if cmd.startswith((':', '*')) else ':' + cmd


_N3300A = LoadDialect(
    key='n3300a', family='Keysight N3300A / HP-Agilent 6050A, 6060B',
    idn_pattern=r'(N33\d\dA|605\dA|606\dB)',
    emulator_idn='HEWLETT-PACKARD,6060B,HAILEMU01,A.02.01',
    cc_mode=Cmd('MODE:CURR', 'MODE:CURRent'), cc_mode_query=Cmd('MODE?'),
    cc_mode_replies=('CURR', 'CURRENT'),
    current=Setting('CURR {a}', 'CURR?', '[:SOURce]:CURRent[:LEVel][:IMMediate][:AMPLitude]'),
    input=Switch('INP ON', 'INP OFF', 'INP?', 'INPut[:STATe]'),
    range=Setting('CURR:RANG {a}', 'CURR:RANG?', '[:SOURce]:CURRent:RANGe'),
    protection=Setting('CURR:PROT {a}', 'CURR:PROT?', '[:SOURce]:CURRent:PROTection[:LEVel]'),
    protection_enable=Cmd('CURR:PROT:STAT ON', '[:SOURce]:CURRent:PROTection:STATe'),
    clear_protection=Cmd('INP:PROT:CLE', 'INPut:PROTection:CLEar'),
    analog_always_on=True,
    also=(('mode VOLT', 'MODE:VOLTage'), ('mode RES', 'MODE:RESistance')),
)

LOAD_DIALECTS: Registry[LoadDialect] = Registry('load dialect', {
    'n3300a': _N3300A,
    'hp6060b': _N3300A,
    'dl3000': LoadDialect(
        key='dl3000', family='Rigol DL3000',
        idn_pattern=r'DL30\d\d',
        emulator_idn='RIGOL TECHNOLOGIES,DL3021,HAILEMU02,00.01.02',
        cc_mode=Cmd(':SOUR:FUNC CURR', '[:SOURce]:FUNCtion'),
        cc_mode_query=Cmd(':SOUR:FUNC?', '[:SOURce]:FUNCtion'), cc_mode_replies=('CURR', 'CC'),
        current=Setting(':SOUR:CURR:LEV:IMM {a}', ':SOUR:CURR:LEV:IMM?',
                        '[:SOURce]:CURRent[:LEVel][:IMMediate]'),
        input=Switch(':SOUR:INP:STAT ON', ':SOUR:INP:STAT OFF', ':SOUR:INP:STAT?',
                     '[:SOURce]:INPut[:STATe]'),
        meas_volt=Cmd(':MEAS:VOLT?', MEAS_VOLT.node), meas_curr=Cmd(':MEAS:CURR?', MEAS_CURR.node),
        range=Setting(':SOUR:CURR:RANG {a}', ':SOUR:CURR:RANG?', '[:SOURce]:CURRent:RANGe'),
        undervoltage=Setting(':SOUR:CURR:VON {v}', ':SOUR:CURR:VON?', '[:SOURce]:CURRent:VON',
                             hi=150.0),
        overvoltage=Setting(':SOUR:CURR:VLIM {v}', ':SOUR:CURR:VLIM?',
                            '[:SOURce]:CURRent:VLIMit', hi=155.0),
        also=(('ignore', '[:SOURce]:SENSe'),),
    ),
    'sdl1000x': LoadDialect(
        key='sdl1000x', family='Siglent SDL1000X',
        idn_pattern=r'SDL10\d\dX',
        emulator_idn='Siglent Technologies,SDL1020X,HAILEMU03,1.1.1.21',
        cc_mode=Cmd(':SOUR:FUNC CURR', '[:SOURce]:FUNCtion'),
        cc_mode_query=Cmd(':SOUR:FUNC?', '[:SOURce]:FUNCtion'),
        cc_mode_replies=('CURR', 'CURRENT'),
        current=Setting(':SOUR:CURR:LEV:IMM {a}', ':SOUR:CURR:LEV:IMM?',
                        '[:SOURce]:CURRent[:LEVel][:IMMediate]'),
        input=Switch(':SOUR:INP:STAT ON', ':SOUR:INP:STAT OFF', ':SOUR:INP:STAT?',
                     '[:SOURce]:INPut[:STATe]'),
        range=Setting(':SOUR:CURR:IRANG {a}', ':SOUR:CURR:IRANG?', '[:SOURce]:CURRent:IRANGe'),
        protection=Setting(':SOUR:CURR:PROT:LEV {a}', ':SOUR:CURR:PROT:LEV?',
                           '[:SOURce]:CURRent:PROTection:LEVel'),
        protection_enable=Cmd(':SOUR:CURR:PROT:STAT ON', '[:SOURce]:CURRent:PROTection:STATe'),
        analog=Switch(':SOUR:EXT:INPUT:STAT ON', ':SOUR:EXT:INPUT:STAT OFF',
                      ':SOUR:EXT:INPUT:STAT?', '[:SOURce]:EXTernal:INPUT[:STATe]'),
    ),
    'bk8600': LoadDialect(
        key='bk8600', family='B&K Precision 8600 (SCPI)',
        idn_pattern=r'86[0-2]\d',
        emulator_idn='B&K Precision,8600,HAILEMU04,1.37-1.42',
        setup=('remote', 'cls'), remote=Cmd('SYST:REM', 'SYSTem:REMote'),
        cc_mode=Cmd('FUNC CURR', '[:SOURce]:FUNCtion'),
        cc_mode_query=Cmd('FUNC?', '[:SOURce]:FUNCtion'), cc_mode_replies=('CURR', 'CURRENT'),
        current=Setting('CURR {a}', 'CURR?', '[:SOURce]:CURRent[:LEVel][:IMMediate]'),
        input=Switch('INP ON', 'INP OFF', 'INP?', '[:SOURce]:INPut[:STATe]'),
        protection=Setting('CURR:PROT {a}', 'CURR:PROT?', '[:SOURce]:CURRent:PROTection[:LEVel]'),
        protection_enable=Cmd('CURR:PROT:STAT ON', '[:SOURce]:CURRent:PROTection:STATe'),
        undervoltage=Setting('VOLT:ON {v}', 'VOLT:ON?', '[:SOURce]:VOLTage:ON', hi=150.0),
        also=(('local', 'SYSTem:LOCal'),),
    ),
    'chroma63600': LoadDialect(
        key='chroma63600', family='Chroma 63600',
        idn_pattern=r'636[0-4]\d',
        emulator_idn='Chroma,63640-80-80,HAILEMU05,1.00',
        setup=('select', 'cls'), select=Setting('CHAN {channel}', 'CHAN?', 'CHANnel[:LOAD]', hi=1),
        cc_mode=Cmd('MODE {mode}'), cc_mode_query=Cmd('MODE?'), cc_mode_replies=('CCL', 'CCM', 'CCH'),
        current=Setting('CURR:STAT:L1 {a}', 'CURR:STAT:L1?', 'CURRent:STATic:L1'),
        input=Switch('LOAD ON', 'LOAD OFF', 'LOAD?', 'LOAD[:STATe]'),
        undervoltage=Setting('CONF:VOLT:ON {v}', 'CONF:VOLT:ON?', 'CONFigure:VOLTage:ON', hi=80.0),
        clear_protection=Cmd('LOAD:PROT:CLE', 'LOAD:PROTection:CLEar'),
        protection_query=Cmd('LOAD:PROT?', 'LOAD:PROTection'),
        low_range_a=6.0,
    ),
})
DIALECTS = LOAD_DIALECTS


def _close(a: float, b: float) -> bool:
    return abs(a - b) <= 1e-3 + 1e-3 * abs(a)


class ScpiLoad(DCLoad):
    """A SCPI electronic load. ``link`` is a :class:`ScpiLink` on any transport."""

    def __init__(self, link: ScpiLink, dialect: str | LoadDialect, *, channel: int = 1,
                 measure_current: bool = True, name: str = 'load'):
        self.link = link
        self.dialect = LOAD_DIALECTS[dialect] if isinstance(dialect, str) else dialect
        self.channel = channel
        self.measure_current = measure_current
        self.name = name
        self.idn = ''
        self._range_a: float | None = None
        self._pending = ''
        d = self.dialect
        self._meas = d.meas_volt.send + (';' + _colon(d.meas_curr.send) if measure_current else '')
        self._nmeas = 2 if measure_current else 1

    # -- helpers
    def _cmd(self, template: str, **kw) -> str:
        return template.format(channel=self.channel, **kw)

    def _mode(self, range_a: float | None) -> str:
        d = self.dialect
        if d.low_range_a is None:
            return ''
        return 'CCL' if (range_a is not None and range_a <= d.low_range_a) else 'CCH'

    def _set_current_cmd(self, current_a: float) -> str:
        return self._cmd(self.dialect.current.set, a=fmt(current_a))

    # -- interface
    def identify(self) -> str:
        self.idn = self.link.query('*IDN?')
        if not re.search(self.dialect.idn_pattern, self.idn):
            raise ConfigurationError(
                f'{self.link.resource}: *IDN? answered {self.idn!r}, which is not a '
                f'{self.dialect.family} (dialect {self.dialect.key!r})')
        return self.idn

    def configure(self, limits: LoadLimits) -> LimitReadback:
        d = self.dialect
        for role in d.setup:
            self.link.write(self._cmd(setup_command(d, role)))
        self.link.drain_errors(d.error_query)            # stale errors from before we came
        # it may still be on from a crash: drive it to zero first
        self.link.write(self._set_current_cmd(0.0))
        self.link.write(d.input.off)
        mode = self._mode(limits.current_range_a)
        self.link.write(self._cmd(d.cc_mode.send, mode=mode))
        reply = self.link.query(d.cc_mode_query.send).upper()
        wanted = (mode,) if mode else d.cc_mode_replies
        if reply not in wanted:
            raise ConfigurationError(f'{self.link.resource}: mode reads back {reply!r}, '
                                     f'expected one of {wanted}')
        back = LimitReadback()
        if limits.current_range_a is not None and d.range is not None:
            self._set_and_check(back, 'current_range_a', d.range, limits.current_range_a,
                                at_least=True)
        self._range_a = limits.current_range_a
        if limits.current_protection_a is not None and d.protection is not None:
            self._set_and_check(back, 'current_protection_a', d.protection,
                                limits.current_protection_a)
            if d.protection_enable is not None:
                self.link.write(self._cmd(d.protection_enable.send))
        if limits.undervoltage_v is not None and d.undervoltage is not None:
            self._set_and_check(back, 'undervoltage_v', d.undervoltage, limits.undervoltage_v)
        if limits.overvoltage_v is not None and d.overvoltage is not None:
            self._set_and_check(back, 'overvoltage_v', d.overvoltage, limits.overvoltage_v)
        self.link.check_errors('configure', d.error_query)
        return back

    def _set_and_check(self, back: LimitReadback, key: str, setting: Setting, value: float,
                       at_least: bool = False) -> None:
        arg = fmt(value)
        self.link.write(self._cmd(setting.set, a=arg, v=arg))
        if setting.query is None:
            return
        got = self.link.query_float(self._cmd(setting.query))
        back.values[key] = got
        ok = got >= value - 1e-9 if at_least else _close(value, got)
        if not ok:
            raise ConfigurationError(f'{self.link.resource}: {key} reads back {got:g} after '
                                     f'setting {value:g} ({setting.set.split()[0]})')

    def enable_analog(self) -> None:
        d = self.dialect
        if d.analog_always_on:
            return
        if d.analog is None:
            raise ConfigurationError(f'{d.family}: no external analog programming input in '
                                     f'this driver (dialect {d.key!r})')
        self.link.write(self._cmd(d.analog.on))
        self.link.check_errors('enable analog programming', d.error_query)

    def set_current(self, current_a: float) -> None:
        self.link.write(self._set_current_cmd(current_a))

    def current_setpoint(self) -> float:
        return self.link.query_float(self._cmd(self.dialect.current.query))

    def set_input(self, on: bool) -> None:
        self.link.write(self.dialect.input.on if on else self.dialect.input.off)

    def input_state(self) -> bool:
        return self.link.query_bool(self.dialect.input.query)

    def _measurement(self, values: list[float]) -> Measurement:
        if self._nmeas == 2:
            return Measurement(values[0], values[1])
        return Measurement(values[0])

    def measure(self) -> Measurement:
        return self._measurement(self.link.query_floats(self._meas, self._nmeas))

    def write(self, current_a: float) -> None:
        """The set point and the readback request, one compound message; :meth:`read` takes
        the reply."""
        self._pending = self._set_current_cmd(current_a) + ';' + _colon(self._meas)
        self.link.write(self._pending)

    def read(self) -> Measurement:
        return self._measurement(self.link.read_floats(self._pending, self._nmeas))

    def drain_errors(self) -> list[tuple[int, str]]:
        return self.link.drain_errors(self.dialect.error_query)

    def safe_state(self) -> list[str]:
        problems: list[str] = []
        safe_call(problems, 'current 0', self.link.write, self._set_current_cmd(0.0))
        safe_call(problems, 'input off', self.link.write, self.dialect.input.off)
        if not problems:   # confirm (also makes the sequence synchronous with the instrument)
            try:
                if self.input_state():
                    problems.append('input off: the load still reports its input on')
            except Exception as exc:  # noqa: BLE001 - never raise from here
                problems.append(f'input off: cannot confirm: {exc}')
        return problems

    def close(self) -> None:
        self.link.transport.close()


def open_scpi_load(resource: str, dialect: str, *, timeout_s: float = 1.0, channel: int = 1,
                   measure_current: bool = True, name: str = 'load') -> ScpiLoad:
    from ..transport import VisaTransport

    try:
        transport = VisaTransport(resource, timeout_s=timeout_s)
    except InstrumentError:
        raise
    return ScpiLoad(ScpiLink(transport), dialect, channel=channel,
                    measure_current=measure_current, name=name)
