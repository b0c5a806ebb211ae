"""Resolving a run: trial + bench + options -> one validated :class:`RunManifest` (no rclpy).

This is the only place that reads a trial's and a bench's files for a run. Everything is checked
here, before any process starts: the trial (vehicle, mission, cell, timing), the bench and its test
cell, the supervisor's limits (against the trial's cell and the test cell's hard bounds; the bench
file's own limits are checked against them as it loads), the requested duration against the mission.
"""

from __future__ import annotations

import datetime as dt
import platform
import sys
import uuid
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from pydantic import ValidationError

from hail_hw_bridge.config import load_bench
from hail_msgs_py.configio import ConfigError, format_validation_error, resolve_config
from hail_msgs_py.contract import DEFAULT_NAMESPACE, validate_namespace
from hail_msgs_py.env import check_domain_id
from hail_msgs_py.limits import LimitsConfig, limits_errors
from hail_msgs_py.manifest import (
    EMULATOR_START_SOC,
    BenchSpec,
    EmulatorSpec,
    LimitSpec,
    PackSpec,
    RosSpec,
    RunManifest,
    TimingSpec,
    TrialSpec,
)
from hail_msgs_py.snapshot import config_hash
from hail_msgs_py.units import exact_ns, unit_of
from hail_sim.battery import load_cell_parameters
from hail_sim.config import load_trial


_SOFTWARE = ('hail_msgs_py', 'hail_sim', 'hail_hw_bridge', 'hail_supervisor', 'numpy', 'numba',
             'pydantic', 'rosbags', 'ros-jazzy-rclpy', 'pyvisa', 'pyvisa-py', 'pyserial')


def software_versions() -> dict[str, str]:
    out = {'python': platform.python_version()}
    for name in _SOFTWARE:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = 'not installed'
    return out


def resolve_limits(trial) -> tuple[LimitsConfig, dict[str, LimitSpec]]:
    """The supervisor's limits of a trial (its ``limits`` section, validated with the trial), each
    value with its source."""
    cfg = trial.trial.section('limits') or LimitsConfig()
    source = str(Path(trial.source).resolve())
    units = {name: unit_of(field) for name, field in LimitsConfig.model_fields.items()}
    specs = {}
    for name, value in cfg.model_dump(mode='json', exclude={'actions'}).items():
        where = f'trial {source}: limits.{name}' if name in cfg.model_fields_set else 'default'
        specs[name] = LimitSpec(value=value, unit=units.get(name, ''), source=where)
    return cfg, specs


def _check_leftover(function: str, bench) -> None:
    """The emulated load can start with ``function`` left set: its persona (the bench's SCPI
    dialect) models it, or ConfigError naming what it models."""
    if function == 'fixed':
        return
    from hail_hw_bridge.drivers.scpi_load import LOAD_DIALECTS
    from hail_hw_bridge.emulator.frontends import leftover_functions
    d = LOAD_DIALECTS[bench.load.dialect]
    if function not in leftover_functions(d):
        raise ConfigError(f'--emulator-leftover {function}: the {d.key} load persona models '
                          f'{", ".join(leftover_functions(d)) or "none"}')


def resolve_run(trial: str | Path, *, bench: str = 'none', timing: str = '', fidelity: str | None = None,
                duration_s: float | None = None, imperfections: str = 'ideal', latency_s: float = 0.0,
                seed: int = 1, snapshot_period_s: float = 0.0, overrun_policy: str = 'budget',
                run_id: str | None = None, namespace: str = DEFAULT_NAMESPACE,
                domain_id: int | None = None, domain_leased: bool = False,
                emulator_leftover: str = 'fixed', block_samples: int | None = None,
                emulator_soc: float = EMULATOR_START_SOC) -> RunManifest:
    """Resolve a run. ``bench``: 'none' (pure), 'emulated' or a bench name/path;
    ``snapshot_period_s`` 0: about 20 snapshots over the run, at least 1 sim second apart;
    ``namespace`` and ``domain_id``: where its nodes run on the ROS graph (``domain_leased``: the
    runner chose the domain); ``emulator_leftover``: the emulated load starts with this function
    left set (it must be one the bench's load persona models); ``block_samples``: I/O periods per
    demand block in realtime HAIL (None: the trial's sim.block_samples, which lockstep and pure
    timings ignore; given for another timing: refused)."""
    try:
        ros = RosSpec(namespace=validate_namespace(namespace),
                      domain_id=None if domain_id is None else check_domain_id(domain_id),
                      domain_leased=domain_leased)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    rt = load_trial(trial, {'fidelity': fidelity} if fidelity else None)
    source = str(Path(rt.source).resolve())
    for w in rt.warnings:  # unusual, not refused: said before anything starts (as hail-sim does)
        print(f'hail: warning: {source}: {w}', file=sys.stderr, flush=True)
    fid = rt.fidelity
    pure = bench == 'none'
    timing = timing or ('asap' if pure else 'lockstep')
    bench_spec = test_pack = emulator = None
    if pure:
        if rt.trial.initial_soc_from == 'test_pack_ocv':
            raise ConfigError(f'{source}: initial_soc_from: test_pack_ocv needs a test pack (a HAIL '
                              'run: --bench emulated or a bench config); a pure run starts at the '
                              "vehicle's pack.initial_soc")
        if timing == 'lockstep':
            raise ConfigError('lockstep needs a bench (--bench emulated or a bench config)')
        if timing not in ('asap', 'realtime'):
            raise ConfigError(f'timing {timing!r}: use asap or realtime without a bench')
    else:
        if timing not in ('lockstep', 'realtime'):
            raise ConfigError(f'timing {timing!r}: use lockstep or realtime with a bench')
        bench_path = resolve_config(bench, 'benches')
        b = load_bench(bench_path)
        try:
            test_cell = load_cell_parameters(b.test_cell)
        except ValidationError as e:
            cell_path = resolve_config(b.test_cell, 'packs')
            raise ConfigError(f'{bench_path}: test_cell {b.test_cell!r} is not a usable cell parameter set: '
                              f'{format_validation_error(e, str(cell_path))}') from None
        except ValueError as e:
            raise ConfigError(f'{bench_path}: test_cell {b.test_cell!r} is not a usable cell parameter '
                              f'set: {e}') from None
        _check_test_cell(rt, b.name, test_cell, source)
        # the supervisor's limits watch the test pack: they must fit its cell (the charge
        # temperature range where the bench may charge it)
        errors = limits_errors(rt.trial.section('limits') or LimitsConfig(), test_cell.ratings,
                               test_cell.name, charging=b.min_test_current_a < 0)
        if errors:
            raise ConfigError(f'invalid configuration in {source} (on bench {bench_path}, test cell '
                              f'{b.test_cell}):\n' + '\n'.join(f'  {e}' for e in errors))
        emulated = 'emulator:' in b.model_dump_json()  # its instruments are hail-bench's
        if not emulated and timing == 'lockstep':
            raise ConfigError('real instruments cannot run in lockstep: use --timing realtime')
        bench_spec = BenchSpec(name=b.name, source=str(Path(bench_path).resolve()), emulated=emulated,
                               config=b.model_dump(mode='json'))
        test_pack = PackSpec(cell=b.test_cell, series=b.test_series, parallel=b.test_parallel)
        if emulated:
            _check_leftover(emulator_leftover, b)
            if not 0.0 <= emulator_soc <= 1.0:
                raise ConfigError(f'--emulator-soc {emulator_soc:g}: a SOC is between 0 and 1')
            emulator = EmulatorSpec(imperfections=imperfections, latency_s=latency_s, seed=seed,
                                    lockstep=timing == 'lockstep', load_leftover=emulator_leftover,
                                    soc=emulator_soc)
    if emulator is None and emulator_leftover != 'fixed':
        raise ConfigError(f'--emulator-leftover {emulator_leftover}: needs an emulated bench')
    if emulator is None and emulator_soc != EMULATOR_START_SOC:
        raise ConfigError(f'--emulator-soc {emulator_soc:g}: needs an emulated bench')
    h_ns = exact_ns(rt.step(), 'plant step')
    n_sub = rt.steps_per_period()
    mission_s = float(rt.mission.duration)
    if duration_s is not None and duration_s > mission_s * (1 + 1e-9):
        raise ConfigError(f'--duration {duration_s:g} s is longer than mission {rt.mission.name!r} '
                          f'({mission_s:g} s): shorten it or use a longer mission')
    duration = float(duration_s) if duration_s else mission_s
    n_periods = int(round(duration / (n_sub * rt.step())))  # as the sim loop counts them
    if n_periods < 1:
        raise ConfigError(f'--duration {duration:g} s is shorter than one I/O period')
    # periodic snapshots: about 20 over the run unless asked (at most one a sim second)
    snapshot_period_s = float(snapshot_period_s or max(duration / 20.0, 1.0))
    if block_samples is not None:
        if block_samples < 1:
            raise ConfigError(f'--block {block_samples}: a block holds at least 1 sample')
        if block_samples > 1 and (pure or timing != 'realtime'):
            raise ConfigError(f'--block {block_samples}: blocks stream realtime HAIL only (--timing '
                              f'realtime with a bench)')
        block = block_samples
    else:
        block = rt.trial.sim.block_samples if (not pure and timing == 'realtime') else 1
    if block > n_periods:
        raise ConfigError(f'block of {block} samples is longer than the run ({n_periods} periods)')
    t = TimingSpec(mode='pure' if pure else 'hail', timing=timing, fidelity=fid, plant_step_ns=h_ns,
                   steps_per_period=n_sub, io_period_ns=h_ns * n_sub, duration_s=duration,
                   n_periods=n_periods, snapshot_period_s=snapshot_period_s, overrun_policy=overrun_policy,
                   block_samples=block)
    limits_cfg, limits = resolve_limits(rt)
    pack = rt.vehicle.pack
    return RunManifest(
        run_id=run_id or uuid.uuid4().hex[:12],
        created_utc=dt.datetime.now(dt.timezone.utc).isoformat(timespec='seconds'),
        trial=TrialSpec(name=rt.trial.name, description=rt.trial.description, source=source,
                        config_hash=config_hash(rt.trial, rt.vehicle, rt.mission, fid)),
        timing=t, sim_pack=PackSpec(cell=pack.cell, series=pack.n_series, parallel=pack.m_parallel),
        test_pack=test_pack, bench=bench_spec, emulator=emulator, limits=limits,
        actions={k: v.value for k, v in limits_cfg.actions},
        software=software_versions(), resolved=rt.dump(), ros=ros)


def _check_test_cell(rt, bench_name: str, test_cell, source: str) -> None:
    """A trial runs against a test cell other than its sim pack's only when it says so (trial key
    ``test_cell``, naming the bench's): a bench carrying another cell than the one the sim flies is
    otherwise a mistake, and the trial's HAIL vs Sim figures would compare two different cells."""
    sim_cell = rt.cell.name
    said = rt.trial.test_cell
    where = 'the trial key cell' if rt.trial.cell is not None else f"vehicle {rt.vehicle.name}'s pack.cell"
    if said is None:
        if sim_cell != test_cell.name:
            raise ConfigError(
                f"{source}: the sim pack's cell is {sim_cell} ({where}) but bench {bench_name}'s test "
                f"pack is {test_cell.name} (its test_cell): a trial flies another cell than its test "
                f"pack's only when it says so: set 'test_cell: {test_cell.name}' in the trial (or "
                f"'cell: {test_cell.name}', or a bench with test_cell {sim_cell})")
        return
    try:
        said_name = load_cell_parameters(said).name
    except (FileNotFoundError, ValueError) as e:
        raise ConfigError(f'{source}: test_cell {said!r}: {e}') from None
    if said_name != test_cell.name:
        raise ConfigError(f"{source}: test_cell is {said_name} but bench {bench_name}'s test pack is "
                          f"{test_cell.name} (its test_cell): the trial expects another bench")
