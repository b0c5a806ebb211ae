"""Bench configuration (``config/benches/*.yaml``), validated with pydantic (``extra="forbid"``).

Loading and error formatting are :mod:`hail_msgs_py.configio`'s (errors name the key). A resource can
be a VISA resource string, a pyserial URL (BK 8500), or ``emulator:<endpoint>[:tcp|:pty]``,
resolved against the endpoints the bench emulator printed (its ``--ready-file``). The load
driver and the dialects are names in :mod:`hail_hw_bridge.drivers.registry`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from hail_msgs_py.configio import read_yaml, resolve_config, validate

from .drivers.registry import LOAD_DIALECTS, LOAD_DRIVERS, SUPPLY_DIALECTS


class _Strict(BaseModel):
    model_config = ConfigDict(extra='forbid', frozen=True)


class AnalogSection(_Strict):
    daq_resource: str = Field(description='the analog I/O board (emulator:daq for the emulator)')
    ao_channel: int = Field(0, ge=0)
    vmon_channel: int = Field(0, ge=0)
    icmd2vprgm_gain: float | None = Field(
        None, gt=0, description='V per A; default appendix A: 10/I_upper * 1/1.012')
    vprgm_offset_v: float = Field(0.0, description='I_prgm_trim as a voltage offset')
    vmon2vpack_gain: float = Field(60.0 / 10.0 * 19.55 / 19.3742, gt=0)
    vmon_offset_v: float = 0.0


def _registered(registry):
    """A validator: the value is a key of ``registry`` (the error names the valid keys)."""
    return lambda cls, v: registry.check(v)


class LoadSection(_Strict):
    driver: str = Field(description=f'one of: {", ".join(LOAD_DRIVERS)}')
    dialect: str = Field('n3300a', description=f'SCPI dialect, one of: {", ".join(LOAD_DIALECTS)}')
    resource: str
    timeout_s: float = Field(0.5, gt=0, le=30)
    channel: int = Field(1, ge=1)
    address: int = Field(0, ge=0, le=255, description='BK 8500 address')
    baud_rate: int = Field(9600, gt=0)
    measure_current: bool = True
    range_a: float | None = Field(None, gt=0, description='default: the seed upper limit')
    protection_a: float | None = Field(None, gt=0)
    undervoltage_v: float | None = Field(15.0, ge=0)
    overvoltage_v: float | None = Field(None, gt=0)
    analog: AnalogSection | None = None

    _driver = field_validator('driver')(classmethod(_registered(LOAD_DRIVERS)))
    _dialect = field_validator('dialect')(classmethod(_registered(LOAD_DIALECTS)))

    @model_validator(mode='after')
    def _analog(self):
        if (self.driver == 'analog') != (self.analog is not None):
            raise ValueError("driver 'analog' needs an 'analog' section (and only it)")
        return self


class SupplySection(_Strict):
    dialect: str = Field('generic', description=f'one of: {", ".join(SUPPLY_DIALECTS)}')
    resource: str
    timeout_s: float = Field(0.5, gt=0, le=30)
    channel: int = Field(1, ge=1)
    voltage_v: float = Field(21.0, gt=0, description='CV set point above the pack')
    current_a: float = Field(3.0, ge=0, description='the seed I_dc_supply (Kenwood at 3 A)')
    ovp_v: float | None = Field(21.5, gt=0)

    _dialect = field_validator('dialect')(classmethod(_registered(SUPPLY_DIALECTS)))


class TemperatureSection(_Strict):
    source: Literal['analog', 'none'] = 'analog'
    daq_resource: str | None = Field(None, description='default: the load analog DAQ')
    channel: int = Field(2, ge=0)
    volts_per_c: float = Field(0.010, gt=0, description='LM35: 10 mV/C')
    offset_c: float = 0.0
    every_n_periods: int = Field(10, ge=1, description='read rate unless sampled with Vmon')
    trip_c: float = Field(45.0, description='seed: 45 C comparator')
    warn_c: float = 40.0
    debounce: int = Field(3, ge=1)


class LoggerSection(_Strict):
    resource: str
    period_s: float = Field(2.0, gt=0)


class CommandSection(_Strict):
    min_test_current_a: float = Field(0.0, description='< 0 allows charging, down to -supply')
    max_test_current_a: float = Field(3.0, gt=0)
    slew_a_per_s: float = Field(1000.0, gt=0)
    quantum_a: float = Field(0.0, ge=0, description='0.02: the seed 20 mA command steps')
    load_upper_limit_a: float | None = Field(None, gt=0, description='default seed rule')


class LimitsSection(_Strict):
    fault_low_v: float = 15.0
    warn_low_v: float = 15.5
    warn_high_v: float = 20.8
    fault_high_v: float = 21.0
    debounce: int = Field(5, ge=1)
    current_gain_tol: float = Field(0.045, ge=0)
    current_abs_tol_a: float = Field(0.05, ge=0)
    current_debounce: int = Field(50, ge=1)
    stuck_periods: int = Field(200, ge=0, description='0 disables the stuck-reading check')

    @model_validator(mode='after')
    def _order(self):
        if not (self.fault_low_v <= self.warn_low_v < self.warn_high_v <= self.fault_high_v):
            raise ValueError('need fault_low_v <= warn_low_v < warn_high_v <= fault_high_v')
        return self


class BenchFile(_Strict):
    kind: Literal['bench']
    name: str
    description: str = ''
    test_series: int = Field(5, ge=1, description='cells in series in the test pack')
    test_parallel: int = Field(1, ge=1)
    # the seed's test pack: five Panasonic CGR18650 cells. On the emulated bench the emulator
    # simulates this cell; a smaller one (chen2006, 0.85 Ah) cannot deliver the 5 kn missions'
    # 0.8-1.1 Ah a string
    test_cell: str = Field('cgr18650a', description='cell parameter set of the test pack')

    @field_validator('test_cell')
    @classmethod
    def _known_cell(cls, v: str) -> str:
        # that the set is valid is checked where the run manifest is resolved (the sim's cell model)
        try:
            resolve_config(v, 'packs')
        except FileNotFoundError as exc:
            raise ValueError(f'no cell parameter set {v!r}') from exc
        return v
    load: LoadSection
    supply: SupplySection | None = None
    temperature: TemperatureSection = TemperatureSection()
    logger: LoggerSection | None = None
    command: CommandSection = CommandSection()
    limits: LimitsSection = LimitsSection()
    median_window: int = Field(15, ge=1, description='odd; removes bursts of (w-1)/2 samples')
    watchdog_periods: int = Field(50, ge=1, description='I/O periods without a command -> safe')
    health_poll_s: float = Field(0.5, gt=0, description='input state and error queue poll')
    emulator_control: str | None = Field(
        None, description='emulator-only control endpoint, for lockstep time (emulator:control)')

    @model_validator(mode='after')
    def _checks(self):
        if self.median_window % 2 == 0:
            raise ValueError(f'median_window must be odd, got {self.median_window}')
        if self.command.min_test_current_a < 0 and self.supply is None:
            raise ValueError('command.min_test_current_a < 0 (charging) needs a supply section')
        if self.supply is not None and self.command.min_test_current_a < -self.supply.current_a:
            raise ValueError('command.min_test_current_a is below -supply.current_a')
        return self


def load_bench(name_or_path: str | Path) -> BenchFile:
    """Load and validate a bench file (a name in config/benches or a path)."""
    path = resolve_config(name_or_path, 'benches')
    return validate(BenchFile, read_yaml(Path(path)), str(path))


def bench_from_dict(data: dict, source: str = '<dict>') -> BenchFile:
    return validate(BenchFile, data, source)


def resolve_resource(resource: str, endpoints: dict | None) -> str:
    """``emulator:load`` -> ``TCPIP::127.0.0.1::PORT::SOCKET``; ``emulator:bk8500:pty`` -> path."""
    if not resource.startswith('emulator:'):
        return resource
    parts = resource.split(':')
    name = parts[1]
    via = parts[2] if len(parts) > 2 else 'tcp'
    if endpoints is None:
        raise ValueError(f'{resource!r} needs the emulator endpoints (emulator_endpoints file)')
    eps = endpoints.get('endpoints', endpoints)
    if name not in eps:
        raise ValueError(f'{resource!r}: the emulator has no endpoint {name!r}')
    ep = eps[name]
    if name == 'bk8500':
        return ep['pty'] if via == 'pty' else f"socket://127.0.0.1:{ep['tcp']}"
    if via == 'pty':
        return f"ASRL{ep['pty']}::INSTR"
    return f"TCPIP::127.0.0.1::{ep['tcp']}::SOCKET"


def read_endpoints(path: str | Path | None) -> dict | None:
    if not path:
        return None
    with open(path) as f:
        return json.load(f)
