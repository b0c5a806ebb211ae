"""The run manifest: one resolved, validated description of a run, read by every node and the report.

`hail trial` resolves a trial once (trial, vehicle, mission, cell, bench, limits, timing, seeds)
into a :class:`RunManifest`, writes it to ``<run>/manifest.json`` and into the bag's metadata, and
hands each node its path (parameter ``manifest``). No node reads the trial YAML again: the sim
rebuilds its plant from ``resolved`` (SI numbers, validated with context ``{'si': True}``), the
bridge takes the packs, the I/O period and its bench from here, the supervisor its limits, the
report the test pack and the period.

Times are integer nanoseconds where they must be exact (the plant step and the I/O period are a
whole number of nanoseconds; the period is a whole number of steps). Every limit carries where its
value came from. The manifest also defines the run's other files (results written by the nodes
when they end, :func:`write_json_atomic`). No rclpy here.
"""

from __future__ import annotations

import json
import os
import threading
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from .configio import ConfigError, validate
from .contract import DEFAULT_NAMESPACE, validate_namespace
from .env import MAX_DOMAIN_ID

SCHEMA_VERSION = 1
MANIFEST_FILE = 'manifest.json'


class _Strict(BaseModel):
    model_config = ConfigDict(extra='forbid', frozen=True)


class PackSpec(_Strict):
    """A pack: ``series`` cells in series, ``parallel`` strings, of cell ``cell``."""

    cell: str = Field(description='cell parameter set name (config/packs) or path')
    series: int = Field(ge=1)
    parallel: int = Field(ge=1)

    @property
    def cells(self) -> int:
        return self.series * self.parallel


class TimingSpec(_Strict):
    mode: Literal['pure', 'hail']
    timing: Literal['asap', 'lockstep', 'realtime']
    fidelity: Literal['switching', 'averaged']
    plant_step_ns: int = Field(gt=0)
    steps_per_period: int = Field(ge=1)
    io_period_ns: int = Field(gt=0, description='plant_step_ns * steps_per_period, exactly')
    duration_s: float = Field(gt=0, description='sim seconds this run covers')
    n_periods: int = Field(ge=1)
    snapshot_period_s: float = Field(0.0, ge=0)
    overrun_policy: Literal['continue', 'hold', 'trip', 'budget'] = 'budget'
    block_samples: int = Field(1, ge=1, description=(
        'realtime HAIL: I/O periods per demand/feedback block (#15 point 6); 1: one exchange a period'))

    @model_validator(mode='after')
    def _exact(self):
        if self.io_period_ns != self.plant_step_ns * self.steps_per_period:
            raise ValueError('io_period_ns must be plant_step_ns * steps_per_period')
        if self.block_samples > 1 and (self.mode, self.timing) != ('hail', 'realtime'):
            raise ValueError(f'block_samples {self.block_samples}: blocks stream realtime HAIL only '
                             f'(this run is {self.mode} {self.timing})')
        return self

    @property
    def io_period_s(self) -> float:
        return self.io_period_ns * 1e-9


class LimitSpec(_Strict):
    value: Any
    unit: str = ''
    source: str = Field(description="where the value came from: 'trial <path>: limits.<key>', 'default', ...")


class BenchSpec(_Strict):
    name: str
    source: str = Field(description='the bench file, resolved')
    emulated: bool = Field(description="its instruments are 'emulator:' resources (hail-bench)")
    config: dict = Field(description='the validated bench file (the bridge builds its instruments from it)')


# the emulated test pack's SOC at start, unless a run says otherwise (hail trial --emulator-soc)
EMULATOR_START_SOC = 0.85


class EmulatorSpec(_Strict):
    imperfections: Literal['ideal', 'seed'] = 'ideal'
    latency_s: float = Field(0.0, ge=0)
    seed: int = 1
    lockstep: bool = False
    load_leftover: str = Field('fixed', description="the load starts with this function left set by "
                               "a previous user (hail-bench --load-leftover; 'fixed': none)")
    # the emulated test pack's start: a fit (`hail fit --soc0`) or a check against the emulator's
    # own state needs it from the record, not from hail-bench's defaults
    soc: float = Field(EMULATOR_START_SOC, ge=0.0, le=1.0,
                       description="the emulated test pack's SOC at start (hail-bench --soc)")
    temperature_c: float = Field(25.0, description="its cells' temperature at start (hail-bench "
                                 "--temperature)")


class TrialSpec(_Strict):
    name: str
    description: str = ''
    source: str
    config_hash: str = Field(description='sha256 of the resolved trial, vehicle, mission and fidelity')


class ResolvedConfigs(_Strict):
    """The trial's configuration in SI numbers, complete: the sim needs no file but the cycles'."""

    trial: dict
    vehicle: dict
    mission: dict
    cell: dict


class RosSpec(_Strict):
    """Where on the ROS graph the run's nodes are: `hail trial` starts every node in ``namespace``
    (``--ros-args -r __ns:=<namespace>``) with ``ROS_DOMAIN_ID=<domain_id>``; the report finds the
    bag's topics under the namespace, `hail monitor --domain --namespace` finds the nodes."""

    namespace: str = Field(DEFAULT_NAMESPACE, description='the trial namespace: every relative contract name '
                           'resolves in it (/clock and /diagnostics are global)')
    domain_id: int | None = Field(None, ge=0, le=MAX_DOMAIN_ID, description='ROS_DOMAIN_ID of the run (None: '
                                  'not chosen, whatever ROS_DOMAIN_ID the nodes are started with)')
    domain_leased: bool = Field(False, description='`hail trial` leased the domain (no --domain given)')

    @field_validator('namespace')
    @classmethod
    def _valid_namespace(cls, v: str) -> str:
        return validate_namespace(v)


class ProtocolSpec(_Strict):
    """A bench protocol run (`hail protocol`): the steps (PyBaMM experiment strings, hail_sim.protocol)
    run in the sim's place, on the test pack; checked against the bench when resolved."""

    text: str = Field(description='the protocol as given')
    source: str = Field(description="the file it came from, or 'command line'")
    steps: list[str] = Field(description='the steps, repeats expanded')
    period_s: float = Field(gt=0, description='the I/O period: one set point and one reading')
    lag_periods: int = Field(ge=0, description="how old the bridge's voltage reading is, in periods (its "
                             "median's (w - 1) / 2)")
    pack: dict = Field(description='the test pack as the schedule sees it (hail_sim.protocol.CellPack)')
    bench_range: dict = Field(description='what the bench sinks and sources (hail_sim.protocol.BenchRange)')


class RunManifest(_Strict):
    schema_version: int = SCHEMA_VERSION
    run_id: str
    created_utc: str
    trial: TrialSpec
    timing: TimingSpec
    sim_pack: PackSpec
    test_pack: PackSpec | None = Field(None, description='the bench pack for sim_pack (hail only)')
    bench: BenchSpec | None = None
    emulator: EmulatorSpec | None = None
    limits: dict[str, LimitSpec] = Field(description="the supervisor's limits in force, SI values")
    actions: dict[str, str] = Field(description='what each limit does when it fires')
    software: dict[str, str]
    resolved: ResolvedConfigs
    ros: RosSpec = Field(default_factory=RosSpec, description='namespace and domain of the run')
    protocol: ProtocolSpec | None = Field(None, description='a bench protocol run in the sim\'s place')

    @model_validator(mode='after')
    def _hail_has_bench(self):
        if self.schema_version != SCHEMA_VERSION:
            raise ValueError(f'schema_version {self.schema_version}: this HAIL reads {SCHEMA_VERSION}')
        if (self.timing.mode == 'hail') != (self.test_pack is not None and self.bench is not None):
            raise ValueError('a hail run needs test_pack and bench, a pure run neither')
        return self

    @property
    def test_scale(self) -> float:
        """Power scale from the test pack to the simulated pack (seed eq. 2.1/2.2)."""
        if self.test_pack is None:
            return 1.0
        return self.sim_pack.cells / self.test_pack.cells

    def limit_values(self) -> dict[str, Any]:
        return {k: v.value for k, v in self.limits.items()}


def write_json_atomic(path: str | os.PathLike, data: Any) -> Path:
    """Write JSON to a temporary file beside ``path``, fsync, rename: never a half file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f'.{path.name}.{os.getpid()}.{threading.get_ident()}.tmp')  # per writer
    try:
        with open(tmp, 'w') as f:
            json.dump(data, f, indent=2)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:  # a full disk: the old file stays, no half temporary file beside it
        tmp.unlink(missing_ok=True)
        raise
    return path


def write_manifest(path: str | os.PathLike, manifest: RunManifest) -> Path:
    return write_json_atomic(path, manifest.model_dump(mode='json'))


def load_manifest(path: str | os.PathLike) -> RunManifest:
    """The manifest at ``path`` (a run directory or the file), validated."""
    p = Path(path)
    if p.is_dir():
        p = p / MANIFEST_FILE
    try:
        data = json.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError(f'no run manifest at {p}') from None
    except json.JSONDecodeError as e:
        raise ConfigError(f'{p}: not a valid run manifest (JSON: {e})') from None
    if not isinstance(data, dict):
        raise ConfigError(f'{p}: not a valid run manifest (expected a mapping)')
    return validate(RunManifest, data, str(p))


def manifest_from_json(text: str, source: str = '<manifest>') -> RunManifest:
    return validate(RunManifest, json.loads(text), source)
