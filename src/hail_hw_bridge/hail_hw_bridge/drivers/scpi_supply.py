"""SCPI DC supplies: generic, Keysight E36xx (``INST:NSEL``), Rigol DP800 (``CHn`` syntax)."""

from __future__ import annotations

import re
from dataclasses import dataclass

from ..errors import ConfigurationError
from ..interfaces import DCSupply, LimitReadback, Measurement, SupplyLimits
from .scpi import ScpiLink, fmt, safe_call


@dataclass(frozen=True)
class SupplyDialect:
    key: str
    family: str
    idn_pattern: str
    setup: tuple[str, ...]
    volt: str
    volt_query: str
    curr: str
    curr_query: str
    ovp: tuple[str, ...]
    ovp_query: str
    out_on: str
    out_off: str
    out_query: str
    meas_volt: str
    meas_curr: str
    error_query: str = 'SYST:ERR?'


SUPPLY_DIALECTS: dict[str, SupplyDialect] = {
    'generic': SupplyDialect(
        key='generic', family='generic SCPI supply', idn_pattern=r'.',
        setup=('*CLS',),
        volt='VOLT {v}', volt_query='VOLT?', curr='CURR {a}', curr_query='CURR?',
        ovp=('VOLT:PROT {v}',), ovp_query='VOLT:PROT?',
        out_on='OUTP ON', out_off='OUTP OFF', out_query='OUTP?',
        meas_volt='MEAS:VOLT?', meas_curr='MEAS:CURR?'),
    'e36xx': SupplyDialect(
        key='e36xx', family='Keysight E36xx', idn_pattern=r'E36\d\d',
        setup=('*CLS', 'INST:NSEL {channel}'),
        volt='VOLT {v}', volt_query='VOLT?', curr='CURR {a}', curr_query='CURR?',
        ovp=('VOLT:PROT {v}', 'VOLT:PROT:STAT ON'), ovp_query='VOLT:PROT?',
        out_on='OUTP ON', out_off='OUTP OFF', out_query='OUTP?',
        meas_volt='MEAS:VOLT?', meas_curr='MEAS:CURR?'),
    'dp800': SupplyDialect(
        key='dp800', family='Rigol DP800', idn_pattern=r'DP8\d\d',
        setup=('*CLS',),
        volt=':SOUR{channel}:VOLT {v}', volt_query=':SOUR{channel}:VOLT?',
        curr=':SOUR{channel}:CURR {a}', curr_query=':SOUR{channel}:CURR?',
        ovp=(':SOUR{channel}:VOLT:PROT {v}', ':SOUR{channel}:VOLT:PROT:STAT ON'),
        ovp_query=':SOUR{channel}:VOLT:PROT?',
        out_on=':OUTP CH{channel},ON', out_off=':OUTP CH{channel},OFF',
        out_query=':OUTP? CH{channel}',
        meas_volt=':MEAS:VOLT? CH{channel}', meas_curr=':MEAS:CURR? CH{channel}'),
}


def _close(a: float, b: float) -> bool:
    return abs(a - b) <= 1e-3 + 1e-3 * abs(a)


class ScpiSupply(DCSupply):
    def __init__(self, link: ScpiLink, dialect: str | SupplyDialect = 'generic', *,
                 channel: int = 1, name: str = 'supply'):
        self.link = link
        self.dialect = SUPPLY_DIALECTS[dialect] if isinstance(dialect, str) else dialect
        self.channel = channel
        self.name = name
        self.idn = ''

    def _c(self, tpl: str, **kw) -> str:
        return tpl.format(channel=self.channel, **kw)

    def identify(self) -> str:
        self.idn = self.link.query('*IDN?')
        if not re.search(self.dialect.idn_pattern, self.idn):
            raise ConfigurationError(f'{self.link.resource}: *IDN? answered {self.idn!r}, '
                                     f'which is not a {self.dialect.family}')
        return self.idn

    def configure(self, limits: SupplyLimits) -> LimitReadback:
        d = self.dialect
        for cmd in d.setup:
            self.link.write(self._c(cmd))
        self.link.drain_errors(d.error_query)
        self.link.write(self._c(d.out_off))
        back = LimitReadback()
        if limits.ovp_v is not None:
            self.link.write(self._c(d.ovp[0], v=fmt(limits.ovp_v)))
            for extra in d.ovp[1:]:
                self.link.write(self._c(extra))
            back.values['ovp_v'] = self._check('ovp_v', d.ovp_query, limits.ovp_v)
        self.link.write(self._c(d.volt, v=fmt(limits.voltage_v)))
        back.values['voltage_v'] = self._check('voltage_v', d.volt_query, limits.voltage_v)
        self.link.write(self._c(d.curr, a=fmt(limits.current_a)))
        back.values['current_a'] = self._check('current_a', d.curr_query, limits.current_a)
        self.link.check_errors('configure', d.error_query)
        return back

    def _check(self, key: str, query: str, value: float) -> float:
        got = self.link.query_float(self._c(query))
        if not _close(value, got):
            raise ConfigurationError(f'{self.link.resource}: {key} reads back {got:g} after '
                                     f'setting {value:g}')
        return got

    def set_output(self, on: bool) -> None:
        self.link.write(self._c(self.dialect.out_on if on else self.dialect.out_off))

    def output_state(self) -> bool:
        return self.link.query_bool(self._c(self.dialect.out_query))

    def measure(self) -> Measurement:
        d = self.dialect
        msg = self._c(d.meas_volt) + ';' + (':' if not d.meas_curr.startswith(':') else '') \
            + self._c(d.meas_curr)
        v, i = self.link.query_floats(msg, 2)
        return Measurement(v, i)

    def drain_errors(self) -> list[tuple[int, str]]:
        return self.link.drain_errors(self.dialect.error_query)

    def safe_state(self) -> list[str]:
        problems: list[str] = []
        safe_call(problems, 'output off', self.link.write, self._c(self.dialect.out_off))
        if not problems:
            try:
                if self.output_state():
                    problems.append('output off: the supply still reports its output on')
            except Exception as exc:  # noqa: BLE001 - never raise from here
                problems.append(f'output off: cannot confirm: {exc}')
        return problems

    def close(self) -> None:
        self.link.transport.close()
