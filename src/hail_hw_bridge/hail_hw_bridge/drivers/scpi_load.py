"""SCPI DC loads in constant-current mode, one driver with per-family dialects.

The command strings per family are in :data:`DIALECTS`; the driver code is shared, so a TCPIP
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


@dataclass(frozen=True)
class LoadDialect:
    key: str
    family: str
    idn_pattern: str
    setup: tuple[str, ...]
    cc_mode: str                      # may contain {mode} (Chroma: CCL / CCH by range)
    cc_mode_query: str
    cc_mode_replies: tuple[str, ...]  # accepted replies (upper case)
    set_current: str                  # {a}
    current_query: str
    input_on: str
    input_off: str
    input_query: str
    meas_volt: str = 'MEAS:VOLT?'
    meas_curr: str = 'MEAS:CURR?'
    range_set: str | None = None      # {a}
    range_query: str | None = None
    prot_current: tuple[str, ...] = ()  # {a}; the first is the level, the rest enable it
    prot_current_query: str | None = None
    uv_set: str | None = None         # {v}  Von / minimum voltage
    uv_query: str | None = None
    ov_set: str | None = None         # {v}
    ov_query: str | None = None
    analog_enable: tuple[str, ...] | None = None  # external programming input; None: always on
    analog_disable: tuple[str, ...] = ()
    error_query: str = 'SYST:ERR?'
    low_range_a: float | None = None  # Chroma: CCL up to this, CCH above


def _colon(cmd: str) -> str:
    return cmd if cmd.startswith((':', '*')) else ':' + cmd


DIALECTS: dict[str, LoadDialect] = {
    'n3300a': LoadDialect(
        key='n3300a', family='Keysight N3300A / HP-Agilent 6050A, 6060B',
        idn_pattern=r'(N33\d\dA|605\dA|606\dB)',
        setup=('*CLS',),
        cc_mode='MODE:CURR', cc_mode_query='MODE?', cc_mode_replies=('CURR', 'CURRENT'),
        set_current='CURR {a}', current_query='CURR?',
        input_on='INP ON', input_off='INP OFF', input_query='INP?',
        range_set='CURR:RANG {a}', range_query='CURR:RANG?',
        prot_current=('CURR:PROT {a}', 'CURR:PROT:STAT ON'), prot_current_query='CURR:PROT?',
        analog_enable=None,
    ),
    'dl3000': LoadDialect(
        key='dl3000', family='Rigol DL3000',
        idn_pattern=r'DL30\d\d',
        setup=('*CLS',),
        cc_mode=':SOUR:FUNC CURR', cc_mode_query=':SOUR:FUNC?', cc_mode_replies=('CURR', 'CC'),
        set_current=':SOUR:CURR:LEV:IMM {a}', current_query=':SOUR:CURR:LEV:IMM?',
        input_on=':SOUR:INP:STAT ON', input_off=':SOUR:INP:STAT OFF',
        input_query=':SOUR:INP:STAT?',
        meas_volt=':MEAS:VOLT?', meas_curr=':MEAS:CURR?',
        range_set=':SOUR:CURR:RANG {a}', range_query=':SOUR:CURR:RANG?',
        uv_set=':SOUR:CURR:VON {v}', uv_query=':SOUR:CURR:VON?',
        ov_set=':SOUR:CURR:VLIM {v}', ov_query=':SOUR:CURR:VLIM?',
        analog_enable=(),  # not supported: see AnalogLoad
    ),
    'sdl1000x': LoadDialect(
        key='sdl1000x', family='Siglent SDL1000X',
        idn_pattern=r'SDL10\d\dX',
        setup=('*CLS',),
        cc_mode=':SOUR:FUNC CURR', cc_mode_query=':SOUR:FUNC?', cc_mode_replies=('CURR', 'CURRENT'),
        set_current=':SOUR:CURR:LEV:IMM {a}', current_query=':SOUR:CURR:LEV:IMM?',
        input_on=':SOUR:INP:STAT ON', input_off=':SOUR:INP:STAT OFF',
        input_query=':SOUR:INP:STAT?',
        range_set=':SOUR:CURR:IRANG {a}', range_query=':SOUR:CURR:IRANG?',
        prot_current=(':SOUR:CURR:PROT:LEV {a}', ':SOUR:CURR:PROT:STAT ON'),
        prot_current_query=':SOUR:CURR:PROT:LEV?',
        analog_enable=(':SOUR:EXT:INPUT:STAT ON',),
        analog_disable=(':SOUR:EXT:INPUT:STAT OFF',),
    ),
    'bk8600': LoadDialect(
        key='bk8600', family='B&K Precision 8600 (SCPI)',
        idn_pattern=r'86[0-2]\d',
        setup=('SYST:REM', '*CLS'),
        cc_mode='FUNC CURR', cc_mode_query='FUNC?', cc_mode_replies=('CURR', 'CURRENT'),
        set_current='CURR {a}', current_query='CURR?',
        input_on='INP ON', input_off='INP OFF', input_query='INP?',
        prot_current=('CURR:PROT {a}', 'CURR:PROT:STAT ON'), prot_current_query='CURR:PROT?',
        uv_set='VOLT:ON {v}', uv_query='VOLT:ON?',
        analog_enable=(),
    ),
    'chroma63600': LoadDialect(
        key='chroma63600', family='Chroma 63600',
        idn_pattern=r'636[0-4]\d',
        setup=('CHAN {channel}', '*CLS'),
        cc_mode='MODE {mode}', cc_mode_query='MODE?', cc_mode_replies=('CCL', 'CCM', 'CCH'),
        set_current='CURR:STAT:L1 {a}', current_query='CURR:STAT:L1?',
        input_on='LOAD ON', input_off='LOAD OFF', input_query='LOAD?',
        uv_set='CONF:VOLT:ON {v}', uv_query='CONF:VOLT:ON?',
        analog_enable=(),
        low_range_a=6.0,
    ),
}
DIALECTS['hp6060b'] = DIALECTS['n3300a']


def _close(a: float, b: float) -> bool:
    return abs(a - b) <= 1e-3 + 1e-3 * abs(a)


class ScpiLoad(DCLoad):
    """A SCPI electronic load. ``link`` is a :class:`ScpiLink` on any transport."""

    def __init__(self, link: ScpiLink, dialect: str | LoadDialect, *, channel: int = 1,
                 measure_current: bool = True, name: str = 'load'):
        self.link = link
        self.dialect = DIALECTS[dialect] if isinstance(dialect, str) else dialect
        self.channel = channel
        self.measure_current = measure_current
        self.name = name
        self.idn = ''
        self._range_a: float | None = None
        d = self.dialect
        self._meas = d.meas_volt + (';' + _colon(d.meas_curr) if measure_current else '')
        self._nmeas = 2 if measure_current else 1

    # -- helpers
    def _cmd(self, template: str, **kw) -> str:
        return template.format(channel=self.channel, **kw)

    def _mode(self, range_a: float | None) -> str:
        d = self.dialect
        if d.low_range_a is None:
            return ''
        return 'CCL' if (range_a is not None and range_a <= d.low_range_a) else 'CCH'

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
        for cmd in d.setup:
            self.link.write(self._cmd(cmd))
        self.link.drain_errors(d.error_query)            # stale errors from before we came
        # it may still be on from a crash: drive it to zero first
        self.link.write(self._cmd(d.set_current, a=fmt(0.0)))
        self.link.write(d.input_off)
        mode = self._mode(limits.current_range_a)
        self.link.write(self._cmd(d.cc_mode, mode=mode))
        reply = self.link.query(d.cc_mode_query).upper()
        wanted = (mode,) if mode else d.cc_mode_replies
        if reply not in wanted:
            raise ConfigurationError(f'{self.link.resource}: mode reads back {reply!r}, '
                                     f'expected one of {wanted}')
        back = LimitReadback()
        if limits.current_range_a is not None and d.range_set is not None:
            self._set_and_check(back, 'current_range_a', d.range_set, d.range_query,
                                limits.current_range_a, at_least=True)
        self._range_a = limits.current_range_a
        if limits.current_protection_a is not None and d.prot_current:
            self._set_and_check(back, 'current_protection_a', d.prot_current[0],
                                d.prot_current_query, limits.current_protection_a)
            for extra in d.prot_current[1:]:
                self.link.write(extra)
        if limits.undervoltage_v is not None and d.uv_set is not None:
            self._set_and_check(back, 'undervoltage_v', d.uv_set, d.uv_query,
                                limits.undervoltage_v)
        if limits.overvoltage_v is not None and d.ov_set is not None:
            self._set_and_check(back, 'overvoltage_v', d.ov_set, d.ov_query, limits.overvoltage_v)
        self.link.check_errors('configure', d.error_query)
        return back

    def _set_and_check(self, back: LimitReadback, key: str, set_tpl: str, query: str | None,
                       value: float, at_least: bool = False) -> None:
        arg = fmt(value)
        self.link.write(self._cmd(set_tpl, a=arg, v=arg))
        if query is None:
            return
        got = self.link.query_float(query)
        back.values[key] = got
        ok = got >= value - 1e-9 if at_least else _close(value, got)
        if not ok:
            raise ConfigurationError(f'{self.link.resource}: {key} reads back {got:g} after '
                                     f'setting {value:g} ({set_tpl.split()[0]})')

    def enable_analog(self) -> None:
        d = self.dialect
        if d.analog_enable is None:
            return
        if not d.analog_enable:
            raise ConfigurationError(f'{d.family}: no external analog programming input in '
                                     f'this driver (dialect {d.key!r})')
        for cmd in d.analog_enable:
            self.link.write(cmd)
        self.link.check_errors('enable analog programming', d.error_query)

    def set_current(self, current_a: float) -> None:
        self.link.write(self._cmd(self.dialect.set_current, a=fmt(current_a)))

    def current_setpoint(self) -> float:
        return self.link.query_float(self.dialect.current_query)

    def set_input(self, on: bool) -> None:
        self.link.write(self.dialect.input_on if on else self.dialect.input_off)

    def input_state(self) -> bool:
        return self.link.query_bool(self.dialect.input_query)

    def _measurement(self, values: list[float]) -> Measurement:
        if self._nmeas == 2:
            return Measurement(values[0], values[1])
        return Measurement(values[0])

    def measure(self) -> Measurement:
        return self._measurement(self.link.query_floats(self._meas, self._nmeas))

    def set_and_measure(self, current_a: float) -> Measurement:
        msg = self._cmd(self.dialect.set_current, a=fmt(current_a)) + ';' + _colon(self._meas)
        return self._measurement(self.link.query_floats(msg, self._nmeas))

    def drain_errors(self) -> list[tuple[int, str]]:
        return self.link.drain_errors(self.dialect.error_query)

    def safe_state(self) -> list[str]:
        problems: list[str] = []
        d = self.dialect
        safe_call(problems, 'current 0', self.link.write, self._cmd(d.set_current, a=fmt(0.0)))
        safe_call(problems, 'input off', self.link.write, d.input_off)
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
