"""The trial runner: starts a trial's nodes as processes (the role `ros2 launch` would play),
shows progress, restarts a lost sim from its latest snapshot, handles Ctrl-C, writes the report.
In lockstep on the emulated bench a snapshot also holds the bridge's and the emulator's state: a
lost sim is restarted together with a fresh emulator and bridge restored from the same snapshot
(the old bridge has gone to its safe state on losing the sim), so the trial ends as an
uninterrupted one would.

    hail trial uuv_lwv_3kt_hail_demo --bench emulated --timing lockstep [--domain N] [--namespace NS]

The trial is resolved once into the run manifest (hail_supervisor.resolve; everything is checked
before a process starts) and every node takes its run from that file. Readiness is read from ROS
and from files, never from a node's output: the emulator's ready file, the recorder's first
diagnostics status, the supervisor's `supervisor.start` event, the bridge's lifecycle state
(active); results from the files the sim and the bridge write as they end (`results/`).

A run directory holds everything: `manifest.json`, `params/<node>.yaml` (each node can be started
on its own with `ros2 run <pkg> <exe> --ros-args --params-file params/<node>.yaml`),
`logs/<node>.log`, `processes.json` (every process started, with its PID, as it starts), `bag/`
(rosbag2 MCAP), `snapshots/`, `results/`, `report/` and `run.json` (what ran, exit codes, the
outcome).
The run has a ROS domain and a namespace of its own: by default a free ROS_DOMAIN_ID is leased
(hail_msgs_py.env.TrialLease, held until the runner exits), `--domain N` chooses one (shared with
whatever else runs there), and the pair (domain, namespace) is exclusive on this machine. Every
node is started with ROS_DOMAIN_ID and `--ros-args -r __ns:=<namespace>`; both go into the
manifest (`ros`) and are printed at the start, for `hail monitor --domain N --namespace NS`.
Every child runs in its own session, so Ctrl-C reaches only the runner, which asks the
supervisor for a safe stop (bridge to the safe state first, then the sim, then the bag) and then
stops whatever is left by PID. No process is left behind on any path.

Should the runner itself die, however (SIGKILL included), every child gets a signal from the
kernel (hail_msgs_py.lifeline): the bridge, the sim, the supervisor and the recorder SIGTERM (their
clean exit: the load safe, the sim stopped, the bag closed), the emulator SIGHUP (it serves until
the bridge has let go, at most 5 s). run.json is rewritten atomically from the start (outcome
`running`) at every change, so a killed runner leaves a truthful one. Should the supervisor die
(no shutdown sequence ran), the runner notices within one turn of its loop (0.1 s), records
"supervisor died (signal N)" and runs the sequence itself: the bridge deactivated (read back), the
sim stopped, the bag closed. Before anything starts, the free space where the run goes is checked
against the bag the trial is expected to write (`expected_bag_bytes`); while it runs, the recorder
watches it (recorder_node).

A trial outlives its runner: `hail trial --resume RUN_DIR` continues a run whose runner died
(hail_supervisor.resume says when it can and from which snapshot) in the same directory, with the
same manifest, its processes started again as a killed sim's are (in lockstep the emulator and the
bridge restored from the snapshot), the bag continued (new segments beside the old). run.json then
covers the whole trial: every attempt (`attempts`), the events of all, `rewinds` (each point the
run went back to a snapshot: a sim restarted here, a resume, with wall times; a resume also with
the pause of the bench), `restarts` and `resumes` counted, `wall_s` summed; the outcome is the last
attempt's. The report drops what was recorded after a rewind's snapshot before the rewind (the
abandoned branch) and reads the rest in order.
"""

from __future__ import annotations

import datetime as dt
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import yaml

from hail_msgs_py import contract
from hail_msgs_py.configio import ConfigError
from hail_msgs_py.contract import DEFAULT_NAMESPACE, from_namespace
from hail_msgs_py.env import TrialLease, apply_ros_defaults
from hail_msgs_py.manifest import EMULATOR_START_SOC, MANIFEST_FILE, write_json_atomic, write_manifest

from .bag import MIN_FREE_BYTES, free_bytes
from .processes import NodeProcess, WaitTimeout, fastdds_shm_clean, python_module
from .inject import FaultInjector
from .resolve import resolve_run
from .resume import ResumeError, checked_snapshot, contradictions, plan_resume


def missed_exchanges_text(sim_result: dict | None) -> str:
    """What an outcome must say about missed exchanges (#15: a 120 s realtime trial ended
    'complete' with 379 of them unsaid): a missed exchange is a period the sim ran without that
    period's reply from the bench (in realtime the reply came after the period's deadline, or
    never), on the last bench voltage it had. Periods the clock skipped while the sim was late
    (#15 point 4: run afterwards on the set point the load held) are said too. '' when there was
    neither."""
    res = sim_result or {}
    missed = int(res.get('missed_exchanges', 0) or 0)
    lat = res.get('lateness') or {}
    text = ''
    blocks = res.get('blocks') or {}
    if missed and blocks:   # block-streamed: an exchange is a block
        b = blocks['block_samples']
        n = max(1, -(-int(res.get('periods', 0) or 0) // b))
        text = (f'; {missed} of {n} block exchanges missed ({100.0 * missed / n:.1f} %): the sim ran '
                f'those blocks on an older bench voltage than one block late')
    elif missed:
        n = max(1, int(res.get('periods', 0) or 0))
        text = (f'; {missed} of {n} exchanges missed ({100.0 * missed / n:.1f} %): the sim ran those '
                f'periods on the last bench voltage it had')
    if blocks.get('lost_samples'):
        text += f"; {blocks['lost_samples']} of {blocks['samples_sent']} samples never answered (lost)"
    if lat.get('held_periods'):
        n_held = lat['held_periods']
        text += (f"; {n_held} period{'s' if n_held != 1 else ''} run late on the set point the "
                 f"load held (lateness charge error {lat['charge_error_pct']:.4f} %)")
    return text


@dataclass
class TrialOptions:
    trial: str
    bench: str = 'emulated'  # 'none' = pure simulation, 'emulated' = hail-bench, else a bench config
    timing: str = ''  # lockstep | realtime ('' = lockstep with a bench, asap without)
    out: str | None = None
    duration_s: float | None = None
    fidelity: str | None = None
    imperfections: str = 'ideal'  # emulator: ideal | seed
    latency_s: float = 0.0  # emulator: GPIB-like latency on the load
    seed: int = 1
    emulator_leftover: str = 'fixed'  # emulator: the load's leftover function (hail-bench --load-leftover)
    emulator_soc: float = EMULATOR_START_SOC  # emulator: the test pack's SOC at start (hail-bench --soc)
    snapshot_period_s: float = 0.0
    overrun_policy: str = 'budget'  # realtime: budget | continue | hold | trip (hail_msgs_py.realtime)
    block_samples: int | None = None  # realtime HAIL: periods per demand block (None: the trial's)
    max_restarts: int = 3
    progress: bool = True
    report: bool = True
    start_timeout_s: float = 60.0
    namespace: str = DEFAULT_NAMESPACE  # of every node (their topics and services)
    domain_id: int | None = None  # ROS_DOMAIN_ID; None: lease a free one
    inject: tuple[str, ...] = ()  # 'T:EMUL:...' emulator commands at sim time T (inject.py)
    resume: str | None = None  # a run directory to continue (hail_supervisor.resume)
    given: dict = field(default_factory=dict)  # with resume: the options given (checked against the run)


@dataclass
class RunState:
    recorder_ready: bool = False
    sim_time_s: float = 0.0
    soc: float = float('nan')
    power_w: float = float('nan')
    events: list = field(default_factory=list)
    alarms: int = 0
    restart_requested: bool = False


RECORDER_LEAD_PERIODS = 2000
SIM_END_GRACE_S = 15.0  # the sim has exited: time for the supervisor to end the trial
STEP_TIMEOUT_S = 5.0  # each step of the runner's own safe stop (the supervisor died)
# Bag bytes per I/O period, the largest measured on the shipped trials plus 25 % (zstd MCAP, every
# topic; docs/run.md "Disk"): HAIL 312.5 B (uuv_lwv_3kt_12h_hail, lockstep, 0.5 s period; the demo
# 189 B at 10 ms, realtime 232 B), pure 69 B (uuv_lwv_3kt_demo and hev_udds, averaged, 10 ms)
BAG_BYTES_PER_PERIOD = {'hail': 400, 'pure': 90}


def expected_bag_bytes(manifest, n_periods: int | None = None) -> int:
    """The bag a run is expected to write, from its number of I/O periods (those left of it)."""
    n = manifest.timing.n_periods if n_periods is None else n_periods
    return n * BAG_BYTES_PER_PERIOD[manifest.timing.mode]


def check_free_space(manifest, run_dir: Path, n_periods: int | None = None) -> None:
    """Refuses (TrialError) a run whose expected bag (of ``n_periods``, default all) and the
    recorder's stop margin do not fit in the free space where the run directory goes."""
    n_periods = manifest.timing.n_periods if n_periods is None else n_periods
    need = expected_bag_bytes(manifest, n_periods) + MIN_FREE_BYTES
    free = free_bytes(run_dir)
    if free < need:
        raise TrialError(
            f'not enough free disk space for {run_dir}: {free / 1e6:.2f} MB free, the trial needs about '
            f'{need / 1e6:.2f} MB ({n_periods} I/O periods x '
            f'{BAG_BYTES_PER_PERIOD[manifest.timing.mode]} B of bag + a {MIN_FREE_BYTES / 1e6:g} MB margin '
            f'for the end of the run): free some space, choose another --out or a shorter --duration')


def _died(rc: int) -> str:
    return f'signal {-rc}' if rc < 0 else f'exit code {rc}'


class TrialError(RuntimeError):
    pass


def write_params(path: Path, params: dict) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': params}}, sort_keys=False))
    return path


class TrialRunner:
    SIM_MODULE = 'hail_sim.sim_node'  # what runs in the sim's place (a protocol: hail_sim.protocol_node)

    def __init__(self, opts: TrialOptions):
        self.plan = None  # what a resumed run continues from
        if opts.resume:
            try:
                self.plan = plan = plan_resume(opts.resume)
            except ResumeError as e:
                raise TrialError(str(e)) from None
            bad = contradictions(plan, opts.given)
            if bad:
                raise TrialError(f'--resume {plan.run_dir}: options that contradict its manifest: '
                                 + '; '.join(bad))
            m = plan.manifest
            # a domain the first attempt leased was no choice of the trial's: a free one is leased
            # again (--domain picks one); one chosen with --domain is used again
            domain = opts.given.get('domain') if m.ros.domain_leased else m.ros.domain_id
            opts = replace(opts, trial=m.trial.name, bench=plan.previous.get('bench') or opts.bench,
                           namespace=m.ros.namespace, domain_id=domain, inject=())
        self.opts = opts
        stamp = dt.datetime.now().strftime('%Y%m%d-%H%M%S')
        from hail_msgs_py.contract import validate_namespace
        try:
            validate_namespace(opts.namespace)
            # held until the runner ends: no other HAIL run on this machine takes this domain
            # (leased) or this domain and namespace (either way)
            self.lease = TrialLease(opts.namespace, opts.domain_id)
        except (ValueError, RuntimeError) as e:
            raise TrialError(str(e)) from None
        try:
            self._setup(opts, stamp)
        except BaseException:
            self.lease.release()
            raise

    def _setup(self, opts: TrialOptions, stamp: str) -> None:
        if self.plan is not None:  # the run's own manifest, never resolved again
            self.manifest = m = self.plan.manifest
        else:
            try:
                self.manifest = m = self._resolve(opts)
            except (ConfigError, FileNotFoundError) as e:
                raise TrialError(str(e)) from None
        self.namespace, self.domain_id = m.ros.namespace, self.lease.domain_id  # a resumed run's own
        self.pure = m.timing.mode == 'pure'
        self.emulated = bool(m.bench and m.bench.emulated)  # its instruments are hail-bench's
        self.timing = m.timing.timing
        try:  # checked before anything is written or started
            self.injector = FaultInjector(opts.inject, emulated=self.emulated, duration_s=m.timing.duration_s)
        except ValueError as e:
            raise TrialError(str(e)) from None
        self.endpoints_file = ''  # the emulator's, once started (a restart replaces it)
        self.bridge_gone_handled = True  # no bridge yet (a pure run has none)
        if self.plan is not None:
            self.dir = self.plan.run_dir
            left = 1.0 - self.plan.snapshot_sim_s / m.timing.duration_s
            check_free_space(m, self.dir, math.ceil(m.timing.n_periods * left))
            self.manifest_path = (self.dir / MANIFEST_FILE).resolve()
        else:
            self.dir = Path(opts.out) if opts.out else Path('out') / f'{m.trial.name}-{stamp}'
            if self.dir.exists() and any(self.dir.iterdir()):
                raise TrialError(f'run directory {self.dir} exists and is not empty')
            check_free_space(m, self.dir)
            self.dir.mkdir(parents=True, exist_ok=True)
            self.manifest_path = write_manifest(self.dir / MANIFEST_FILE, m).resolve()
        self.results = (self.dir / 'results').resolve()
        self.env = dict(os.environ)
        apply_ros_defaults(self.env)
        self.env['PYTHONUNBUFFERED'] = '1'
        self.env['ROS_DOMAIN_ID'] = str(self.domain_id)  # every child, the emulator too
        self.env.setdefault('ROS_LOG_DIR', str(self.dir / 'logs' / 'ros'))
        self.procs: dict[str, NodeProcess] = {}
        self.pids: list[dict] = []
        self.state = RunState()
        self.restarts = 0  # this attempt's (max_restarts)
        # the record of the attempts before this one (a resumed run): carried on whole
        self.before = _attempts_before(self.plan, self.results) if self.plan else {}
        self.rewinds: list[dict] = list(self.before.get('rewinds', []))
        self.resume_pending = None  # a resume's rewind, until the loop runs again
        if self.plan is not None:
            self.pids = list(self.plan.previous_pids)
        self.ros_closed = True
        self.outcome = 'running'
        self.reason = ''
        self.duration = m.timing.duration_s
        self.t0 = time.monotonic()
        self.run_changed = True  # run.json is rewritten at the next turn of the loop
        self.record_error = ''

    def _resolve(self, opts: TrialOptions):
        """The run's manifest (a protocol run resolves its own: hail_supervisor.protocols)."""
        return resolve_run(
            opts.trial, bench=opts.bench, timing=opts.timing, fidelity=opts.fidelity,
            duration_s=opts.duration_s, imperfections=opts.imperfections, latency_s=opts.latency_s,
            seed=opts.seed, snapshot_period_s=opts.snapshot_period_s,
            overrun_policy=opts.overrun_policy, namespace=opts.namespace,
            domain_id=self.lease.domain_id, domain_leased=self.lease.leased,
            emulator_leftover=opts.emulator_leftover, emulator_soc=opts.emulator_soc,
            block_samples=opts.block_samples)

    # -- processes -------------------------------------------------------------------------------
    def _start(self, name: str, args: list[str]) -> NodeProcess:
        log = self.dir / 'logs' / f'{name}.log'
        log.parent.mkdir(parents=True, exist_ok=True)
        # from this (the main) thread: a child's death signal follows the thread that started it
        p = NodeProcess(args, self.env, name=name, log_path=log, new_session=True,
                        die_with_parent=True).start()
        self.procs[name] = p
        self.pids.append({'name': name, 'pid': p.pid, 'attempt': self.plan.attempt if self.plan else 0})
        # every process this run started, as it starts (a restart adds a line): for an operator, a
        # test or a later clean-up that must find them by PID
        self._write_record('processes.json', self.pids)
        self._write_run()
        return p

    def _node(self, name: str, module: str, params: dict) -> NodeProcess:
        pf = write_params(self.dir / 'params' / f'{name}.yaml', params)
        return self._start(name, python_module(module, '--ros-args', '-r', f'__ns:={self.namespace}',
                                               '--params-file', str(pf)))

    @property
    def lockstep_bench(self) -> bool:
        """Lockstep HAIL (always on the emulated bench): sim, bridge and emulator snapshot together."""
        return not self.pure and self.timing == 'lockstep'

    def _sim_params(self, resume: str = '') -> dict:
        p = {'manifest': str(self.manifest_path), 'result_file': str(self.results / 'sim.json'),
             'snapshot_dir': str((self.dir / 'snapshots').resolve()),
             # start only once the recorder and the supervisor hear the sim, and the bridge and
             # the recorder hear its demands: the bag holds the first period too (this runner's
             # progress view is not counted: the same file starts the graph by hand)
             'min_state_subscribers': 2, 'min_demand_subscribers': 2, 'supervised': True}
        if self.timing == 'lockstep':
            # a starved recorder slows the trial instead of losing messages: 2000 periods of
            # slack, well inside the loop topics' depth of 10 000
            p['recorder_lead_periods'] = RECORDER_LEAD_PERIODS
        if self.lockstep_bench:
            p['bridge_state'] = 'required'  # every snapshot holds the bridge's and emulator's state
        if resume:
            p['resume_from'] = resume
        return p

    def _wait(self, proc: NodeProcess, ready, what: str) -> None:
        """Until ``ready()`` (spinning the monitoring node): a TrialError naming ``what`` if the
        process exits first or the start timeout passes."""
        deadline = time.monotonic() + self.opts.start_timeout_s
        while not ready():
            if proc.poll() is not None:
                raise TrialError(f'{what} exited with code {proc.poll()} before it was ready: '
                                 f'{proc.output_tail(5)}')
            if time.monotonic() > deadline:
                raise TrialError(f'{what} was not ready within {self.opts.start_timeout_s:g} s')
            self._spin(0.05)

    def _start_emulator(self) -> str:
        """hail-bench with the manifest's test pack; returns its endpoints file."""
        ready = (self.dir / 'bench.json').resolve()  # absolute: the bridge's params name it
        ready.unlink(missing_ok=True)  # a restart: the new emulator's ports, not the old ones
        # its test pack and settings from the manifest (the same command starts it by hand)
        proc = self._start('bench_emulator', python_module(
            'hail_hw_bridge.emulator', '--manifest', str(self.manifest_path), '--ready-file', str(ready),
            '--no-pty', '--state-file', str((self.dir / 'bench_state.json').resolve())))
        self._wait(proc, ready.exists, 'the bench emulator')
        self.endpoints_file = str(ready)
        return str(ready)

    def _start_bridge(self, endpoints: str, restore_from: str = '') -> None:
        params = {'manifest': str(self.manifest_path), 'emulator_endpoints': endpoints, 'auto_start': True,
                  'result_file': str(self.results / 'bridge.json')}
        if restore_from:
            params['restore_from'] = restore_from
        self.bridge_active = False
        self.bridge_gone_handled = False  # this bridge's unasked end not yet seen (_bridge_gone)
        br = self._node('bridge', 'hail_hw_bridge.bridge_node', params)
        self._wait(br, self._bridge_is_active, 'the bridge')

    def _bridge_is_active(self) -> bool:
        """The bridge's lifecycle state, asked over its standard get_state service (in the trial's
        namespace, as the runner's node is)."""
        from lifecycle_msgs.msg import State
        from lifecycle_msgs.srv import GetState
        if self.bridge_active:
            return True
        cli = self.clients.get('bridge_state')
        if cli is None:
            cli = self.clients['bridge_state'] = self.node.create_client(
                GetState, contract.BRIDGE_GET_STATE)
        if not cli.service_is_ready():
            return False
        pending, asked_at = self.clients.get('bridge_state_future', (None, 0.0))
        if pending is not None and not pending.done() and time.monotonic() - asked_at > 1.0:
            # a reply can be lost while the reply path is still being matched (the bridge logs
            # "failed to send response"): ask again rather than wait for it forever
            cli.remove_pending_request(pending)
            pending = None
        if pending is None:
            self.clients['bridge_state_future'] = (cli.call_async(GetState.Request()), time.monotonic())
            return False
        if not pending.done():
            return False
        del self.clients['bridge_state_future']
        res = pending.result()
        self.bridge_active = res is not None and res.current_state.id == State.PRIMARY_STATE_ACTIVE
        return self.bridge_active

    def _bridge_gone(self, bridge) -> None:
        """The bridge process ended while the trial runs (killed, crashed, shut down from
        elsewhere): nothing may be driving the instruments, and the load may still be on. The bench
        gets the bridge's safe-state sequence once more, from a process of its own
        (hail_hw_bridge.safe_state: the instruments read back), and the outcome is an event; the
        supervisor ends the trial (lost bridge, or its lifecycle leaving active)."""
        self.bridge_gone_handled = True
        cmd = python_module('hail_hw_bridge.safe_state', '--manifest', str(self.manifest_path),
                            '--emulator-endpoints', self.endpoints_file)
        try:
            out = subprocess.run(cmd, env=self.env, capture_output=True, text=True, timeout=60)
            line = (out.stdout.strip().splitlines() or [''])[-1]
            said = json.loads(line) if line.startswith('{') else {'confirmed': False, 'message': (
                f'hail_hw_bridge.safe_state exited {out.returncode}: {(out.stderr or out.stdout)[-300:]}')}
        except (OSError, subprocess.TimeoutExpired) as e:
            said = {'confirmed': False, 'message': f'safe state not attempted: {e}'}
        from hail_msgs_py import records as r
        self._runner_event(r.Level.OK if said.get('confirmed') else r.Level.ERROR, 'runner.bridge_gone',
                           f'the bridge exited ({bridge.poll()}): {said["message"]}')
        self.run_changed = True

    def _supervisor_started(self) -> bool:
        """Its start event, for this run (another trial on the domain has another run_id)."""
        return any(e.name == 'supervisor.start' and dict(e.values).get('run_id') == self.manifest.run_id
                   for e in self.state.events)

    def start_all(self) -> None:
        # a resumed run: its bag continued, the bridge (with the emulator) and the sim from the snapshot
        snap = str(self.plan.snapshot) if self.plan else ''
        endpoints = self._start_emulator() if self.emulated else ''
        rec = self._node('recorder', 'hail_supervisor.recorder_node', {
            'bag_path': str((self.dir / 'bag').resolve()), 'segment_s': 10.0, 'append': bool(snap),
            'manifest': str(self.manifest_path), 'supervised': True})
        self._wait(rec, lambda: self.state.recorder_ready, 'the recorder')
        sup = self._node('supervisor', 'hail_supervisor.supervisor_node',
                         {'manifest': str(self.manifest_path)})
        self._wait(sup, self._supervisor_started, 'the supervisor')
        if not self.pure:
            self._start_bridge(endpoints, restore_from=snap if self.lockstep_bench else '')
        sim = self._node('sim', self.SIM_MODULE, self._sim_params(resume=snap))
        self._say(f'sim started (pid {sim.pid})' + (f', resumed from {Path(snap).name}' if snap else ''))

    def stop_all(self) -> None:
        """Everything still running, stopped by PID: bridge before emulator, in reverse order."""
        for name in reversed(list(self.procs)):
            p = self.procs[name]
            if p.poll() is None:
                p.stop(timeout=10.0)
        fastdds_shm_clean()

    # -- monitoring ------------------------------------------------------------------------------
    def _monitor_node(self):
        import rclpy
        from hail_msgs_py import records as r
        from hail_msgs_py import ros
        from hail_msgs_py.ros import create_record_subscription
        self.ctx = rclpy.Context()
        # its own participant: the same LOCALHOST defaults, domain and namespace as the nodes it
        # starts (relative contract names resolve in the trial's namespace)
        ros.init(['hail_trial'], context=self.ctx, domain_id=self.domain_id)
        node = rclpy.create_node(contract.RUNNER_NODE, context=self.ctx, namespace=self.namespace)

        def on_pack(s):
            if self.resume_pending is not None:
                self._resume_running()
            self.state.sim_time_s = s.stamp_ns * 1e-9
            self.state.soc = s.soc
            self.state.power_w = s.power_w
            for inj in self.injector.due(self.state.sim_time_s, self.endpoints_file):
                self.run_changed = True
                self._say(f'inject at sim {inj.sent_sim_s:.3f} s (asked {inj.at_s:g} s): {inj.command}'
                          + (f'; emulator: {"; ".join(inj.errors)}' if inj.errors else ''))

        def on_diagnostics(rep):  # /diagnostics is global: this trial's recorder, not another rig's
            for e in rep.entries:
                if not from_namespace(e, self.namespace):
                    continue
                if e.name == f'{contract.RECORDER_NODE}: bag':
                    self.state.recorder_ready = True
                elif e.name == f'{contract.RECORDER_NODE}: disk' and not self.reason:
                    # the recorder asked the supervisor for a safe stop: this is why
                    self.reason = f'recorder: {e.message}'
                    self._runner_event(r.Level.ERROR, 'recorder.disk', e.message)

        def on_events(rep):
            for e in rep.entries:
                if dict(e.values).get('run_id', self.manifest.run_id) != self.manifest.run_id:
                    continue  # another trial's supervisor in this namespace of the domain
                self.state.events.append(e)
                if int(e.level) >= 1:
                    self.state.alarms += 1
                if e.name == 'limit.lost_sim' and dict(e.values).get('action') == 'restart':
                    self.state.restart_requested = True
                self._say(f'[{e.level.name}] {e.name}: {e.message}')
                self.run_changed = True

        create_record_subscription(node, 'sim_pack_state', on_pack)
        create_record_subscription(node, 'events', on_events)
        create_record_subscription(node, 'diagnostics', on_diagnostics)
        return node

    # -- the record --------------------------------------------------------------------------------
    def _summary(self) -> dict:
        wall = time.monotonic() - self.t0
        b = self.before  # the attempts before this one (a resumed run; {} otherwise)
        summary = {'trial': self.manifest.trial.name, 'run_id': self.manifest.run_id,
                   'outcome': self.outcome, 'reason': self.reason, 'runner_pid': os.getpid(),
                   'namespace': self.namespace, 'domain_id': self.domain_id,
                   'bench': self.opts.bench, 'timing': self.timing,
                   'restarts': b.get('restarts', 0) + self.restarts, 'attempt_restarts': self.restarts,
                   'resumes': b.get('resumes', 0) + (self.plan is not None),
                   'attempt': self.plan.attempt if self.plan else 0,
                   'wall_s': b.get('wall_s', 0.0) + wall, 'attempt_wall_s': wall,
                   'sim_time_s': self.state.sim_time_s,
                   'exit_codes': {n: p.poll() for n, p in self.procs.items()},
                   'events': b.get('events', []) + [[e.level.name, e.name, e.message]
                                                    for e in self.state.events],
                   'rewinds': self.rewinds, 'attempts': b.get('attempts', []),
                   'injections': self.injector.record()}
        for name in ('sim', 'bridge'):  # after restarts, the run that finished
            result = self._result(name)
            if result:
                summary[name] = result
        return summary

    def _write_run(self) -> None:
        """run.json as the run stands, atomically: a killed runner leaves `running`, never half a
        file."""
        self.run_changed = False
        self._write_record('run.json', self._summary())

    def _write_record(self, name: str, data) -> None:
        """A JSON file of the run directory, atomically; a full disk is said once (the previous
        file stays) and does not stop the run."""
        try:
            write_json_atomic(self.dir / name, data)
        except OSError as e:
            if not self.record_error:
                self._say(f'{name} not written: {e}')
            self.record_error = str(e)

    def _spin(self, timeout_s: float) -> None:
        self.executor.spin_once(timeout_sec=timeout_s)
        if self.run_changed:
            self._write_run()

    def _runner_event(self, level, name: str, message: str) -> None:
        """An event of the runner's own, in run.json's events beside the supervisor's."""
        from hail_msgs_py import records as r
        self.state.events.append(r.StatusEntry(level, name, message, 'hail_trial'))
        self._say(f'[{level.name}] {name}: {message}')
        self.run_changed = True

    def _say(self, text: str) -> None:
        if self.bar is not None:
            self.bar.write(text)
        else:
            print(text, flush=True)

    def _restart_sim(self) -> None:
        self.state.restart_requested = False
        rc = self.procs['sim'].poll()
        if rc in (0, 3):  # it finished and said so: the supervisor ends the trial
            self._say(f'the sim has finished (exit code {rc}): not restarted')
            return
        if not self.pure and self.timing == 'realtime':
            # the bridge has gone to its safe state (command watchdog) and real time cannot be
            # replayed: a new sim alone would only meet a tripped bridge
            raise TrialError('the sim was lost in a realtime HAIL run: not restartable (the bridge '
                             'is in its safe state; restarts need lockstep on the emulated bench)')
        if self.lockstep_bench and rc is None:
            # silent but running: in lockstep it waits for the bridge, and its own reply timeout
            # ends the run if the bridge is gone (a lost bridge fails the trial; no restart)
            self._say('the sim is silent but still running (waiting for the bridge): not restarted')
            return
        snaps = sorted((self.dir / 'snapshots').glob('snapshot_*.npz'))
        if self.restarts >= self.opts.max_restarts or not snaps:
            why = 'no snapshot to restart from' if not snaps else f'{self.restarts} restarts already'
            raise TrialError(f'the sim was lost and cannot be restarted: {why}')
        snap = snaps[-1].resolve()
        try:
            meta = checked_snapshot(snap, self.manifest)
        except ResumeError as e:
            raise TrialError(f'the sim was lost and cannot be restarted: {e}') from None
        self.restarts += 1
        old = self.procs.pop('sim')
        if old.poll() is None:
            old.stop()
        self.procs[f'sim_run{self.restarts}'] = old
        if self.lockstep_bench:
            self._restart_bench(snap, meta)
        else:
            self._rewind('restart', snap, meta, reached_sim_s=self.state.sim_time_s)
        self._say(f'restarting the sim from {snap.name} (restart {self.restarts})')
        self.procs['sim'] = self._node('sim', self.SIM_MODULE, self._sim_params(resume=str(snap)))
        self._say(f'sim restarted (pid {self.procs["sim"].pid})')

    def _restart_bench(self, snap: Path, meta: dict) -> None:
        """Lockstep: the bridge tripped to its safe state when the sim went (its command
        watchdog) and the emulator's time has run past the snapshot. Both are replaced by fresh
        processes, the bridge restoring itself and the emulator from the snapshot (checked to hold
        their state: resume.checked_snapshot)."""
        for name in ('bridge', 'bench_emulator'):  # the bridge first: it leaves the load off
            old = self.procs.pop(name)
            if old.poll() is None:
                old.stop()
            self.procs[f'{name}_run{self.restarts}'] = old
        # every writer of the old branch is gone: the rewind from now on
        self._rewind('restart', snap, meta, reached_sim_s=self.state.sim_time_s)
        self._say(f'restarting the emulator and the bridge from {snap.name}')
        self._start_bridge(self._start_emulator(), restore_from=str(snap))

    def _rewind(self, kind: str, snap: Path, meta: dict, **more) -> dict:
        """The run goes back to snapshot ``snap``: recorded in run.json's `rewinds`, from this wall
        time on (what the bag got before it, stamped at or after the snapshot's sim time, is the
        abandoned branch: the report drops it)."""
        entry = {'kind': kind, 'snapshot': snap.name, 'sim_time_s': float(meta['sim_time_s']),
                 'wall_ns': time.time_ns(), **more}
        self.rewinds.append(entry)
        self.run_changed = True
        return entry

    def _begin_resume(self) -> None:
        """A resumed run, before any process starts: the rewind and the runner's event."""
        from hail_msgs_py import records as r
        plan, prev = self.plan, self.before['attempts'][-1]
        since = _utc(plan.paused_since_ns) if plan.paused_since_ns else None
        self.resume_pending = self._rewind(
            'resume', plan.snapshot, {'sim_time_s': plan.snapshot_sim_s}, attempt=plan.attempt,
            previous_outcome=prev.get('outcome'), previous_runner_pid=prev.get('runner_pid'),
            reached_sim_s=plan.killed_at_sim_s, paused_from_utc=since, paused_to_utc=None, pause_s=None)
        self._runner_event(
            r.Level.WARN, 'runner.resume',
            f'resuming the run (attempt {plan.attempt}) from {plan.snapshot.name} at sim '
            f'{plan.snapshot_sim_s:.3f} s; the last attempt ({prev.get("outcome")}: '
            f'{prev.get("reason", "")}) reached sim {plan.killed_at_sim_s:.3f} s, its record after sim '
            f'{plan.snapshot_sim_s:.3f} s is replaced' + (f'; {"; ".join(plan.notes)}' if plan.notes else ''))

    def _resume_running(self) -> None:
        """The resumed sim's first pack state: the loop runs again, the bench's pause ends."""
        from hail_msgs_py import records as r
        entry, self.resume_pending = self.resume_pending, None
        now = time.time_ns()
        entry['paused_to_utc'] = _utc(now)
        since = self.plan.paused_since_ns
        entry['pause_s'] = (now - since) * 1e-9 if since else None
        self._runner_event(
            r.Level.OK, 'runner.resume.running',
            f'the loop runs again from sim {entry["sim_time_s"]:.3f} s: the '
            f'{"run" if self.pure else "bench"} paused '
            + (f'{entry["pause_s"]:.1f} s (from {entry["paused_from_utc"]} to {entry["paused_to_utc"]} UTC)'
               if since else f'until {entry["paused_to_utc"]} UTC (its start unknown: nothing recorded)'))

    def run(self) -> int:
        from rclpy.executors import SingleThreadedExecutor
        self.bar = None
        self.node = node = self._monitor_node()
        self.clients: dict = {}
        self.executor = executor = SingleThreadedExecutor(context=self.ctx)
        executor.add_node(node)
        interrupted = False
        self._write_run()  # outcome running, from the first moment
        how = ' (leased)' if self.lease.leased else ' (shared with another run)' if self.lease.shared else ''
        self._say(f'{self.manifest.trial.name}: ROS domain {self.domain_id}{how}, namespace '
                  f'{self.namespace}; watch it with: hail monitor --domain {self.domain_id} '
                  f'--namespace {self.namespace}')
        try:
            if self.plan is not None:
                self._begin_resume()
            self.start_all()
            if self.opts.progress:
                from tqdm import tqdm
                self.bar = tqdm(total=round(self.duration), unit='sim s', desc=self.manifest.trial.name,
                                dynamic_ncols=True)
            sup = self.procs['supervisor']
            ended_at = None  # when the sim process was first seen ended
            last_post = ''
            while sup.poll() is None:
                self._spin(0.1)
                if self.state.restart_requested:
                    self._restart_sim()
                bridge = self.procs.get('bridge')
                if bridge is not None and bridge.poll() is not None and not self.bridge_gone_handled:
                    self._bridge_gone(bridge)
                sim = self.procs['sim']
                if sim.poll() not in (None, 0, 3) and not self.state.sim_time_s:
                    # died before its first period (bad start): nothing will end the trial otherwise
                    raise TrialError(f'the sim exited with {sim.poll()} before starting: '
                                     f'{sim.output_tail(2)}')
                if sim.poll() in (0, 3):
                    # it ended and said so on /diagnostics, which starts the supervisor's shutdown
                    # sequence; should that report not arrive, the trial must still end
                    ended_at = ended_at or time.monotonic()
                    if time.monotonic() - ended_at > SIM_END_GRACE_S and not self.reason:
                        self.reason = (f'the sim exited (code {sim.poll()}) but its last report did not '
                                       f'reach the supervisor within {SIM_END_GRACE_S:g} s: safe stop')
                        self._say(self.reason)
                        self._safe_stop(executor, node)
                else:
                    ended_at = None
                if self.bar is not None:
                    n = min(round(self.state.sim_time_s), self.bar.total)
                    post = (f'SOC {self.state.soc:.4f} P {self.state.power_w:.1f} W '
                            f'alarms {self.state.alarms}')
                    if n != self.bar.n or post != last_post:  # redraw only on change
                        self.bar.n, last_post = n, post
                        self.bar.set_postfix_str(post, refresh=True)
            if self._supervisor_died():
                self.outcome = 'failed'
                self._safe_stop_without_supervisor()
            else:
                self.outcome = 'complete' if sup.poll() == 0 else 'failed'
        except KeyboardInterrupt:
            interrupted = True
            self.outcome = 'interrupted'
            self._say('Ctrl-C: safe stop (bridge first, then the sim, then the bag)')
            self._safe_stop(executor, node)
        except (TrialError, WaitTimeout) as e:
            self.outcome = 'failed'
            self.reason = str(e)
            self._say(f'trial failed: {e}')
            if 'supervisor' in self.procs:
                self._safe_stop(executor, node)
        finally:
            if self.bar is not None:
                self.bar.close()
            for name in ('sim', 'recorder'):
                p = self.procs.get(name)
                if p is not None and p.poll() is None:
                    try:
                        p.wait_exit(15)
                    except Exception:  # noqa: BLE001 - stopped by PID below
                        pass
            self.stop_all()
            self.lease.release()  # every child is gone: the domain and namespace are free again
        ends = [e for e in self.state.events if e.name == 'shutdown.bag']
        if ends and not self.reason:
            self.reason = dict(ends[-1].values).get('reason', ends[-1].message)
        self.reason += missed_exchanges_text(self._result('sim'))
        self._write_run()
        if self.opts.report and (self.dir / 'bag' / 'metadata.yaml').exists():
            try:  # from whatever was recorded (every listed segment is whole)
                print(f'report: {self._report()}')
            except OSError as e:  # a full disk
                print(f'report not written: {e}', flush=True)
        print(f'{self.manifest.trial.name}: {self.outcome} ({self.reason}); run directory {self.dir}')
        self._close_ros(node)
        if interrupted:
            return 130
        return 0 if self.outcome == 'complete' else 3

    def _report(self) -> Path:
        """The run's report from its bag; returns the report file."""
        from .report import build_report
        return build_report(self.dir) / 'report.md'

    def _close_ros(self, node, timeout_s: float = 5.0) -> None:
        """The monitoring participant destroyed in a helper thread, bounded. Once its peers are
        gone, Fast DDS can block in a writer's destruction (seen once in the two-namespace test:
        the runner hung in Publisher.destroy with every child gone); the run's files are written
        before this, and main_trial exits regardless."""
        def close():
            node.destroy_node()
            self.ctx.try_shutdown()
        t = threading.Thread(target=close, name='ros-teardown', daemon=True)
        t.start()
        t.join(timeout_s)
        self.ros_closed = not t.is_alive()
        if not self.ros_closed:
            print(f'(the ROS teardown did not finish within {timeout_s:g} s: exiting without it)', flush=True)

    def _result(self, name: str) -> dict:
        """What node ``name`` wrote as it ended (results/<name>.json), {} if it wrote nothing."""
        path = self.results / f'{name}.json'
        try:
            return json.loads(path.read_text())
        except (FileNotFoundError, json.JSONDecodeError):
            return {}

    def _safe_stop(self, executor, node) -> None:
        """Asks the supervisor; should it be gone or die on the way, the runner does it itself."""
        from std_srvs.srv import Trigger
        sup = self.procs.get('supervisor')
        if sup is None:
            return
        if sup.poll() is None:
            cli = node.create_client(Trigger, contract.SERVICES['safe_stop'].name)
            if cli.wait_for_service(timeout_sec=5.0):
                cli.call_async(Trigger.Request())  # the supervisor's exit is the answer that counts
                deadline = time.monotonic() + 20.0
                while sup.poll() is None and time.monotonic() < deadline:
                    self._spin(0.1)
        if sup.poll() is not None and self._supervisor_died():
            self._safe_stop_without_supervisor()

    def _supervisor_died(self) -> bool:
        """The supervisor's process has ended without its shutdown sequence (no `shutdown.bag`
        event, which it publishes and has acknowledged before it closes the bag and exits). Sets
        the reason ("supervisor died (signal 9)")."""
        sup = self.procs['supervisor']
        rc = sup.poll()
        if rc in (0, 3):  # its own exit codes: the last events may still be on their way
            end = time.monotonic() + 1.0
            while time.monotonic() < end and not self._sequence_ended():
                self._spin(0.05)
        if self._sequence_ended():
            return False
        why = (f'supervisor died ({_died(rc)})' if rc not in (0, 3) else
               f'supervisor exited ({_died(rc)}) without its shutdown sequence')
        self.reason = why if not self.reason else f'{self.reason}; {why}'
        from hail_msgs_py import records as r
        self._runner_event(r.Level.ERROR, 'runner.supervisor_died',
                           f'{why}: the runner takes the safe stop (bridge, sim, bag)')
        return True

    def _sequence_ended(self) -> bool:
        return any(e.name == 'shutdown.bag' for e in self.state.events)

    def _call(self, srv_type, name: str, request):
        """A service call from the runner's node, spun here, at most STEP_TIMEOUT_S: (reply, why
        not)."""
        cli = self.clients.get(name)
        if cli is None:
            cli = self.clients[name] = self.node.create_client(srv_type, name)
        full = self.node.resolve_service_name(name)
        if not cli.wait_for_service(timeout_sec=STEP_TIMEOUT_S):
            return None, f'{full} not available'
        fut = cli.call_async(request)
        deadline = time.monotonic() + STEP_TIMEOUT_S
        while not fut.done() and time.monotonic() < deadline:
            self._spin(0.02)
        if not fut.done():
            cli.remove_pending_request(fut)
            return None, f'{full}: no reply within {STEP_TIMEOUT_S:g} s'
        return fut.result(), ''

    def _safe_stop_without_supervisor(self) -> None:
        """The supervisor's shutdown sequence, run by the runner: the bridge to its safe state
        first (lifecycle deactivate, then its state read back; failing that, its process stopped,
        which takes it to the safe state on the way out), then the sim, then the bag. Each step is
        an event `runner.shutdown.*` in run.json."""
        from lifecycle_msgs.msg import State, Transition
        from lifecycle_msgs.srv import ChangeState, GetState
        from std_srvs.srv import Trigger

        from hail_msgs_py import records as r
        ok_level = {True: r.Level.OK, False: r.Level.ERROR}
        bridge = self.procs.get('bridge')
        if bridge is not None and bridge.poll() is None:
            res, err = self._call(ChangeState, contract.BRIDGE_CHANGE_STATE, ChangeState.Request(
                transition=Transition(id=Transition.TRANSITION_DEACTIVATE)))
            st, err2 = self._call(GetState, contract.BRIDGE_GET_STATE, GetState.Request())
            if st is not None and st.current_state.id == State.PRIMARY_STATE_INACTIVE:
                ok, msg = True, 'bridge deactivated (read back: inactive): load input off'
            else:
                state = st.current_state.label if st is not None else f'unknown: {err2}'
                why = err or ('refused' if res is not None and not res.success else '')
                bridge.stop(timeout=10.0)  # its exit path is the safe state too
                ok = bridge.poll() is not None
                msg = (f'deactivate failed ({why or "no reply"}; state {state}): bridge process stopped '
                       f'(exit code {bridge.poll()})')
            self._runner_event(ok_level[ok], 'runner.shutdown.bridge', msg)
        sim = self.procs.get('sim')
        if sim is not None and sim.poll() is None:
            res, err = self._call(Trigger, contract.SERVICES['stop'].name, Trigger.Request())
            if res is None:
                sim.stop(timeout=10.0)
            self._runner_event(r.Level.OK, 'runner.shutdown.sim',
                               res.message if res is not None else f'sim stopped by PID ({err})')
        rec = self.procs.get('recorder')
        if rec is not None and rec.poll() is None:
            res, err = self._call(Trigger, contract.SERVICES['close_bag'].name, Trigger.Request())
            self._runner_event(ok_level[res is not None], 'runner.shutdown.bag',
                               res.message if res is not None else f'recorder: {err} (stopped by PID)')


def _utc(wall_ns: int) -> str:
    return dt.datetime.fromtimestamp(wall_ns * 1e-9, dt.timezone.utc).strftime('%Y-%m-%d %H:%M:%S.%f')[:-3]


def _attempts_before(plan, results: Path) -> dict:
    """What the attempts before a resumed one leave to its run.json: each attempt's own record (the
    last one's outcome as the report tells it, 'runner died' for a killed runner, and the results
    its sim and bridge wrote on their way out), their events, rewinds, restarts, resumes and wall
    time."""
    from .report import runner_outcome
    prev = plan.previous
    last = {k: v for k, v in runner_outcome(prev).items()
            if k not in ('attempts', 'events', 'rewinds', 'injections')}
    for name in ('sim', 'bridge'):  # the next attempt's nodes write theirs over them
        try:
            last[name] = json.loads((results / f'{name}.json').read_text())
        except (FileNotFoundError, json.JSONDecodeError):
            pass
    last['attempt'] = prev.get('attempt', 0)
    last['restarts'] = prev.get('attempt_restarts', prev.get('restarts', 0))
    last['wall_s'] = prev.get('attempt_wall_s', prev.get('wall_s', 0.0))
    return {'attempts': prev.get('attempts', []) + [last], 'events': prev.get('events', []),
            'rewinds': prev.get('rewinds', []), 'restarts': prev.get('restarts', 0),
            'resumes': prev.get('resumes', 0), 'wall_s': prev.get('wall_s', 0.0)}


def main_trial(args, given: dict | None = None) -> int:
    """`hail trial`; ``given``: the options given on the command line (with --resume, checked
    against the run's manifest)."""
    opts = TrialOptions(trial=args.trial, bench=args.bench, timing=args.timing or '', out=args.out,
                        duration_s=args.duration, fidelity=args.fidelity, imperfections=args.imperfections,
                        latency_s=args.latency, seed=args.seed, emulator_leftover=args.emulator_leftover,
                        emulator_soc=args.emulator_soc,
                        snapshot_period_s=args.snapshot_period, overrun_policy=args.overrun_policy,
                        block_samples=args.block, namespace=args.namespace, domain_id=args.domain,
                        progress=not args.no_progress, report=not args.no_report, inject=tuple(args.inject),
                        resume=args.resume, given=dict(given or {}))
    try:
        runner = TrialRunner(opts)
    except Exception as e:  # a bad trial or option: named, nothing started
        print(f'hail trial: {e}', file=sys.stderr)
        return 2
    # Ctrl-C and SIGTERM both take the safe-stop path
    signal.signal(signal.SIGTERM, lambda *_: signal.raise_signal(signal.SIGINT))
    rc = runner.run()
    if not runner.ros_closed:  # a hung DDS teardown must not keep a finished trial's runner alive
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(rc)
    return rc
