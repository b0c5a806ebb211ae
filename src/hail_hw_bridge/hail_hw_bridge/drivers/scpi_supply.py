"""SCPI DC supplies: generic, Keysight E36xx (``INST:NSEL``), Rigol DP800 (``CHn`` syntax).

One declarative entry per family in :data:`SUPPLY_DIALECTS`; the emulator's supply persona is
derived from the same entry.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from ..errors import ConfigurationError
from ..interfaces import DCSupply, LimitReadback, Measurement, SupplyLimits
from .scpi import ScpiLink, fmt, safe_call
from .table import Cmd, Registry, Setting, Switch, setup_command


@dataclass(frozen=True)
class SupplyDialect:
    """One SCPI supply family: the driver's commands and what the emulator's persona answers
    (see :class:`~.scpi_load.LoadDialect` for ``setup`` and ``also``)."""

    key: str
    family: str
    idn_pattern: str
    emulator_idn: str
    voltage: Setting                  # {v}
    current: Setting                  # {a}
    ovp: Setting                      # over-voltage protection level, {v}
    output: Switch
    meas_volt: Cmd
    meas_curr: Cmd
    setup: tuple[str, ...] = ('cls',)
    select: Setting | None = None     # output channel selection, {channel}
    ovp_enable: Cmd | None = None
    clear_protection: Cmd | None = None  # clears a latched OVP (persona only so far)
    error_query: str = 'SYST:ERR?'
    also: tuple[tuple[str, str], ...] = ()


_SRC = '[:SOURce#]'
_VOLT = Setting('VOLT {v}', 'VOLT?', _SRC + ':VOLTage[:LEVel][:IMMediate][:AMPLitude]', hi=60.0)
_CURR = Setting('CURR {a}', 'CURR?', _SRC + ':CURRent[:LEVel][:IMMediate][:AMPLitude]', hi=10.0)
_OVP = Setting('VOLT:PROT {v}', 'VOLT:PROT?', _SRC + ':VOLTage:PROTection[:LEVel]')
_OUTP = Switch('OUTP ON', 'OUTP OFF', 'OUTP?', 'OUTPut[:STATe]')
_MEAS_VOLT = Cmd('MEAS:VOLT?', 'MEASure[:SCALar]:VOLTage[:DC]')
_MEAS_CURR = Cmd('MEAS:CURR?', 'MEASure[:SCALar]:CURRent[:DC]')
_OUTP_CLEAR = Cmd('OUTP:PROT:CLE', 'OUTPut:PROTection:CLEar')

SUPPLY_DIALECTS: Registry[SupplyDialect] = Registry('supply dialect', {
    'generic': SupplyDialect(
        key='generic', family='generic SCPI supply', idn_pattern=r'.',
        emulator_idn='HAIL,EMU-SUPPLY,HAILEMU06,1.0',
        voltage=_VOLT, current=_CURR, ovp=_OVP, output=_OUTP,
        meas_volt=_MEAS_VOLT, meas_curr=_MEAS_CURR, clear_protection=_OUTP_CLEAR),
    'e36xx': SupplyDialect(
        key='e36xx', family='Keysight E36xx', idn_pattern=r'E36\d\d',
        emulator_idn='Keysight Technologies,E36312A,HAILEMU07,2.1.0',
        setup=('cls', 'select'),
        select=Setting('INST:NSEL {channel}', 'INST:NSEL?', 'INSTrument:NSELect', hi=3),
        voltage=_VOLT, current=_CURR, ovp=_OVP,
        ovp_enable=Cmd('VOLT:PROT:STAT ON', _SRC + ':VOLTage:PROTection:STATe'),
        output=_OUTP, meas_volt=_MEAS_VOLT, meas_curr=_MEAS_CURR, clear_protection=_OUTP_CLEAR,
        also=(('select by name', 'INSTrument[:SELect]'),)),
    'dp800': SupplyDialect(
        key='dp800', family='Rigol DP800', idn_pattern=r'DP8\d\d',
        emulator_idn='RIGOL TECHNOLOGIES,DP832,HAILEMU08,00.01.16',
        voltage=Setting(':SOUR{channel}:VOLT {v}', ':SOUR{channel}:VOLT?', _VOLT.node, hi=60.0),
        current=Setting(':SOUR{channel}:CURR {a}', ':SOUR{channel}:CURR?', _CURR.node, hi=10.0),
        ovp=Setting(':SOUR{channel}:VOLT:PROT {v}', ':SOUR{channel}:VOLT:PROT?', _OVP.node),
        ovp_enable=Cmd(':SOUR{channel}:VOLT:PROT:STAT ON', _SRC + ':VOLTage:PROTection:STATe'),
        output=Switch(':OUTP CH{channel},ON', ':OUTP CH{channel},OFF', ':OUTP? CH{channel}',
                      _OUTP.node),
        meas_volt=Cmd(':MEAS:VOLT? CH{channel}', _MEAS_VOLT.node),
        meas_curr=Cmd(':MEAS:CURR? CH{channel}', _MEAS_CURR.node),
        clear_protection=_OUTP_CLEAR),
})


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
        for role in d.setup:
            self.link.write(self._c(setup_command(d, role)))
        self.link.drain_errors(d.error_query)
        self.link.write(self._c(d.output.off))
        back = LimitReadback()
        if limits.ovp_v is not None:
            self.link.write(self._c(d.ovp.set, v=fmt(limits.ovp_v)))
            if d.ovp_enable is not None:
                self.link.write(self._c(d.ovp_enable.send))
            back.values['ovp_v'] = self._check('ovp_v', d.ovp.query, limits.ovp_v)
        self.link.write(self._c(d.voltage.set, v=fmt(limits.voltage_v)))
        back.values['voltage_v'] = self._check('voltage_v', d.voltage.query, limits.voltage_v)
        self.link.write(self._c(d.current.set, a=fmt(limits.current_a)))
        back.values['current_a'] = self._check('current_a', d.current.query, limits.current_a)
        self.link.check_errors('configure', d.error_query)
        return back

    def _check(self, key: str, query: str, value: float) -> float:
        got = self.link.query_float(self._c(query))
        if not _close(value, got):
            raise ConfigurationError(f'{self.link.resource}: {key} reads back {got:g} after '
                                     f'setting {value:g}')
        return got

    def set_output(self, on: bool) -> None:
        self.link.write(self._c(self.dialect.output.on if on else self.dialect.output.off))

    def output_state(self) -> bool:
        return self.link.query_bool(self._c(self.dialect.output.query))

    def measure(self) -> Measurement:
        d = self.dialect
        msg = self._c(d.meas_volt.send) + ';' + (':' if not d.meas_curr.send.startswith(':') else '') \
            + self._c(d.meas_curr.send)
        v, i = self.link.query_floats(msg, 2)
        return Measurement(v, i)

    def drain_errors(self) -> list[tuple[int, str]]:
        return self.link.drain_errors(self.dialect.error_query)

    def safe_state(self) -> list[str]:
        problems: list[str] = []
        safe_call(problems, 'output off', self.link.write, self._c(self.dialect.output.off))
        if not problems:
            try:
                if self.output_state():
                    problems.append('output off: the supply still reports its output on')
            except Exception as exc:  # noqa: BLE001 - never raise from here
                problems.append(f'output off: cannot confirm: {exc}')
        return problems

    def close(self) -> None:
        self.link.transport.close()
