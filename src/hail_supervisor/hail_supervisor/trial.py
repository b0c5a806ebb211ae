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
"""

from __future__ import annotations

import datetime as dt
import json
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from hail_msgs_py import contract
from hail_msgs_py.configio import ConfigError
from hail_msgs_py.contract import DEFAULT_NAMESPACE, from_namespace
from hail_msgs_py.env import TrialLease, apply_ros_defaults
from hail_msgs_py.manifest import MANIFEST_FILE, write_json_atomic, write_manifest
from hail_msgs_py.snapshot import load_snapshot

from .processes import NodeProcess, WaitTimeout, fastdds_shm_clean, python_module
from .resolve import resolve_run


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
    snapshot_period_s: float = 0.0
    overrun_policy: str = 'trip'  # realtime: continue | hold | trip
    max_restarts: int = 3
    progress: bool = True
    report: bool = True
    start_timeout_s: float = 60.0
    namespace: str = DEFAULT_NAMESPACE  # of every node (their topics and services)
    domain_id: int | None = None  # ROS_DOMAIN_ID; None: lease a free one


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


class TrialError(RuntimeError):
    pass


def write_params(path: Path, params: dict) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': params}}, sort_keys=False))
    return path


class TrialRunner:
    def __init__(self, opts: TrialOptions):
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
        try:
            self.manifest = m = resolve_run(
                opts.trial, bench=opts.bench, timing=opts.timing, fidelity=opts.fidelity,
                duration_s=opts.duration_s, imperfections=opts.imperfections, latency_s=opts.latency_s,
                seed=opts.seed, snapshot_period_s=opts.snapshot_period_s, overrun_policy=opts.overrun_policy,
                namespace=opts.namespace, domain_id=self.lease.domain_id, domain_leased=self.lease.leased)
        except (ConfigError, FileNotFoundError) as e:
            raise TrialError(str(e)) from None
        self.namespace, self.domain_id = m.ros.namespace, m.ros.domain_id
        self.pure = m.timing.mode == 'pure'
        self.emulated = bool(m.bench and m.bench.emulated)  # its instruments are hail-bench's
        self.timing = m.timing.timing
        self.dir = Path(opts.out) if opts.out else Path('out') / f'{m.trial.name}-{stamp}'
        if self.dir.exists() and any(self.dir.iterdir()):
            raise TrialError(f'run directory {self.dir} exists and is not empty')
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
        self.restarts = 0
        self.ros_closed = True
        self.outcome = 'unknown'
        self.reason = ''
        self.duration = m.timing.duration_s

    # -- processes -------------------------------------------------------------------------------
    def _start(self, name: str, args: list[str]) -> NodeProcess:
        log = self.dir / 'logs' / f'{name}.log'
        log.parent.mkdir(parents=True, exist_ok=True)
        p = NodeProcess(args, self.env, name=name, log_path=log, new_session=True).start()
        self.procs[name] = p
        self.pids.append({'name': name, 'pid': p.pid})
        # every process this run started, as it starts (a restart adds a line): for an operator, a
        # test or a later clean-up that must find them by PID
        write_json_atomic(self.dir / 'processes.json', self.pids)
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
             'min_state_subscribers': 2, 'min_demand_subscribers': 2}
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
            self.executor.spin_once(timeout_sec=0.05)

    def _start_emulator(self) -> str:
        """hail-bench with the manifest's test pack; returns its endpoints file."""
        ready = (self.dir / 'bench.json').resolve()  # absolute: the bridge's params name it
        ready.unlink(missing_ok=True)  # a restart: the new emulator's ports, not the old ones
        # its test pack and settings from the manifest (the same command starts it by hand)
        proc = self._start('bench_emulator', python_module(
            'hail_hw_bridge.emulator', '--manifest', str(self.manifest_path), '--ready-file', str(ready),
            '--no-pty'))
        self._wait(proc, ready.exists, 'the bench emulator')
        return str(ready)

    def _start_bridge(self, endpoints: str, restore_from: str = '') -> None:
        params = {'manifest': str(self.manifest_path), 'emulator_endpoints': endpoints, 'auto_start': True,
                  'result_file': str(self.results / 'bridge.json')}
        if restore_from:
            params['restore_from'] = restore_from
        self.bridge_active = False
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
        pending = self.clients.get('bridge_state_future')
        if pending is None:
            self.clients['bridge_state_future'] = cli.call_async(GetState.Request())
            return False
        if not pending.done():
            return False
        del self.clients['bridge_state_future']
        res = pending.result()
        self.bridge_active = res is not None and res.current_state.id == State.PRIMARY_STATE_ACTIVE
        return self.bridge_active

    def _supervisor_started(self) -> bool:
        """Its start event, for this run (another trial on the domain has another run_id)."""
        return any(e.name == 'supervisor.start' and dict(e.values).get('run_id') == self.manifest.run_id
                   for e in self.state.events)

    def start_all(self) -> None:
        endpoints = self._start_emulator() if self.emulated else ''
        rec = self._node('recorder', 'hail_supervisor.recorder_node', {
            'bag_path': str((self.dir / 'bag').resolve()), 'segment_s': 10.0,
            'manifest': str(self.manifest_path)})
        self._wait(rec, lambda: self.state.recorder_ready, 'the recorder')
        sup = self._node('supervisor', 'hail_supervisor.supervisor_node',
                         {'manifest': str(self.manifest_path)})
        self._wait(sup, self._supervisor_started, 'the supervisor')
        if not self.pure:
            self._start_bridge(endpoints)
        sim = self._node('sim', 'hail_sim.sim_node', self._sim_params())
        self._say(f'sim started (pid {sim.pid})')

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
        from hail_msgs_py import ros
        from hail_msgs_py.ros import create_record_subscription
        self.ctx = rclpy.Context()
        # its own participant: the same LOCALHOST defaults, domain and namespace as the nodes it
        # starts (relative contract names resolve in the trial's namespace)
        ros.init(['hail_trial'], context=self.ctx, domain_id=self.domain_id)
        node = rclpy.create_node('hail_trial_runner', context=self.ctx, namespace=self.namespace)

        def on_pack(s):
            self.state.sim_time_s = s.stamp_ns * 1e-9
            self.state.soc = s.soc
            self.state.power_w = s.power_w

        def on_diagnostics(rep):  # /diagnostics is global: this trial's recorder, not another rig's
            if any(e.name == f'{contract.RECORDER_NODE}: bag' and from_namespace(e, self.namespace)
                   for e in rep.entries):
                self.state.recorder_ready = True

        def on_events(rep):
            for e in rep.entries:
                self.state.events.append(e)
                if int(e.level) >= 1:
                    self.state.alarms += 1
                if e.name == 'limit.lost_sim' and dict(e.values).get('action') == 'restart':
                    self.state.restart_requested = True
                self._say(f'[{e.level.name}] {e.name}: {e.message}')

        create_record_subscription(node, 'sim_pack_state', on_pack)
        create_record_subscription(node, 'events', on_events)
        create_record_subscription(node, 'diagnostics', on_diagnostics)
        return node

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
        self.restarts += 1
        old = self.procs.pop('sim')
        if old.poll() is None:
            old.stop()
        self.procs[f'sim_run{self.restarts}'] = old
        if self.lockstep_bench:
            self._restart_bench(snap)
        self._say(f'restarting the sim from {snap.name} (restart {self.restarts})')
        self.procs['sim'] = self._node('sim', 'hail_sim.sim_node', self._sim_params(resume=str(snap)))
        self._say(f'sim restarted (pid {self.procs["sim"].pid})')

    def _restart_bench(self, snap: Path) -> None:
        """Lockstep: the bridge tripped to its safe state when the sim went (its command
        watchdog) and the emulator's time has run past the snapshot. Both are replaced by fresh
        processes, the bridge restoring itself and the emulator from the snapshot."""
        _, meta = load_snapshot(snap)
        if not meta.get('bridge_state'):
            raise TrialError(f'{snap.name} holds no bridge state: the lockstep bench cannot continue from it')
        for name in ('bridge', 'bench_emulator'):  # the bridge first: it leaves the load off
            old = self.procs.pop(name)
            if old.poll() is None:
                old.stop()
            self.procs[f'{name}_run{self.restarts}'] = old
        self._say(f'restarting the emulator and the bridge from {snap.name}')
        self._start_bridge(self._start_emulator(), restore_from=str(snap))

    def run(self) -> int:
        from rclpy.executors import SingleThreadedExecutor
        self.bar = None
        self.node = node = self._monitor_node()
        self.clients: dict = {}
        self.executor = executor = SingleThreadedExecutor(context=self.ctx)
        executor.add_node(node)
        interrupted = False
        t0 = time.monotonic()
        how = ' (leased)' if self.lease.leased else ' (shared with another run)' if self.lease.shared else ''
        self._say(f'{self.manifest.trial.name}: ROS domain {self.domain_id}{how}, namespace '
                  f'{self.namespace}; watch it with: hail monitor --domain {self.domain_id} '
                  f'--namespace {self.namespace}')
        try:
            self.start_all()
            if self.opts.progress:
                from tqdm import tqdm
                self.bar = tqdm(total=round(self.duration), unit='sim s', desc=self.manifest.trial.name,
                                dynamic_ncols=True)
            sup = self.procs['supervisor']
            ended_at = None  # when the sim process was first seen ended
            last_post = ''
            while sup.poll() is None:
                executor.spin_once(timeout_sec=0.1)
                if self.state.restart_requested:
                    self._restart_sim()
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
        summary = {'trial': self.manifest.trial.name, 'run_id': self.manifest.run_id,
                   'outcome': self.outcome, 'reason': self.reason,
                   'namespace': self.namespace, 'domain_id': self.domain_id,
                   'bench': self.opts.bench, 'timing': self.timing, 'restarts': self.restarts,
                   'wall_s': time.monotonic() - t0, 'sim_time_s': self.state.sim_time_s,
                   'exit_codes': {n: p.poll() for n, p in self.procs.items()},
                   'events': [[e.level.name, e.name, e.message] for e in self.state.events]}
        for name in ('sim', 'bridge'):  # after restarts, the run that finished
            result = self._result(name)
            if result:
                summary[name] = result
        write_json_atomic(self.dir / 'run.json', summary)
        if self.opts.report and (self.dir / 'bag' / 'metadata.yaml').exists():
            from .report import build_report
            out = build_report(self.dir)
            print(f'report: {out / "report.md"}')
        print(f'{self.manifest.trial.name}: {self.outcome} ({self.reason}); run directory {self.dir}')
        self._close_ros(node)
        if interrupted:
            return 130
        return 0 if self.outcome == 'complete' else 3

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
        from std_srvs.srv import Trigger
        sup = self.procs.get('supervisor')
        if sup is None or sup.poll() is not None:
            return
        cli = node.create_client(Trigger, contract.SERVICES['safe_stop'].name)
        if cli.wait_for_service(timeout_sec=5.0):
            cli.call_async(Trigger.Request())  # the supervisor's exit is the answer that counts
            deadline = time.monotonic() + 20.0
            while sup.poll() is None and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.1)


def main_trial(args) -> int:
    opts = TrialOptions(trial=args.trial, bench=args.bench, timing=args.timing or '', out=args.out,
                        duration_s=args.duration, fidelity=args.fidelity, imperfections=args.imperfections,
                        latency_s=args.latency, seed=args.seed, snapshot_period_s=args.snapshot_period,
                        overrun_policy=args.overrun_policy, namespace=args.namespace, domain_id=args.domain,
                        progress=not args.no_progress, report=not args.no_report)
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
