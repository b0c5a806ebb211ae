"""Resolving a run: trial + bench + options -> one validated :class:`RunManifest` (no rclpy).

This is the only place that reads a trial's and a bench's files for a run. Everything is checked
here, before any process starts: the trial (vehicle, mission, cell, timing), the bench and its test
cell, the supervisor's limits, the requested duration against the mission.
"""

from __future__ import annotations

import datetime as dt
import platform
import uuid
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from pydantic import ValidationError

from hail_hw_bridge.config import load_bench
from hail_msgs_py.configio import ConfigError, resolve_config
from hail_msgs_py.contract import DEFAULT_NAMESPACE, validate_namespace
from hail_msgs_py.env import check_domain_id
from hail_msgs_py.limits import LimitsConfig
from hail_msgs_py.manifest import (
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


def resolve_run(trial: str | Path, *, bench: str = 'none', timing: str = '', fidelity: str | None = None,
                duration_s: float | None = None, imperfections: str = 'ideal', latency_s: float = 0.0,
                seed: int = 1, snapshot_period_s: float = 0.0, overrun_policy: str = 'trip',
                run_id: str | None = None, namespace: str = DEFAULT_NAMESPACE,
                domain_id: int | None = None, domain_leased: bool = False) -> RunManifest:
    """Resolve a run. ``bench``: 'none' (pure), 'emulated' or a bench name/path;
    ``snapshot_period_s`` 0: about 20 snapshots over the run, at least 1 sim second apart;
    ``namespace`` and ``domain_id``: where its nodes run on the ROS graph (``domain_leased``: the
    runner chose the domain)."""
    try:
        ros = RosSpec(namespace=validate_namespace(namespace),
                      domain_id=None if domain_id is None else check_domain_id(domain_id),
                      domain_leased=domain_leased)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    rt = load_trial(trial, {'fidelity': fidelity} if fidelity else None)
    source = str(Path(rt.source).resolve())
    fid = rt.fidelity
    pure = bench == 'none'
    timing = timing or ('asap' if pure else 'lockstep')
    bench_spec = test_pack = emulator = None
    if pure:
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
            load_cell_parameters(b.test_cell)
        except (ValidationError, ValueError) as e:
            raise ConfigError(f'{bench_path}: test_cell {b.test_cell!r} is not a usable cell parameter '
                              f'set: {e}') from None
        emulated = 'emulator:' in b.model_dump_json()  # its instruments are hail-bench's
        if not emulated and timing == 'lockstep':
            raise ConfigError('real instruments cannot run in lockstep: use --timing realtime')
        bench_spec = BenchSpec(name=b.name, source=str(Path(bench_path).resolve()), emulated=emulated,
                               config=b.model_dump(mode='json'))
        test_pack = PackSpec(cell=b.test_cell, series=b.test_series, parallel=b.test_parallel)
        if emulated:
            emulator = EmulatorSpec(imperfections=imperfections, latency_s=latency_s, seed=seed,
                                    lockstep=timing == 'lockstep')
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
    t = TimingSpec(mode='pure' if pure else 'hail', timing=timing, fidelity=fid, plant_step_ns=h_ns,
                   steps_per_period=n_sub, io_period_ns=h_ns * n_sub, duration_s=duration,
                   n_periods=n_periods, snapshot_period_s=snapshot_period_s, overrun_policy=overrun_policy)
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
