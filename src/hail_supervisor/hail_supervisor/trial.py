"""The trial runner: starts a trial's nodes as processes (the role `ros2 launch` would play),
shows progress, restarts a lost sim from its latest snapshot, handles Ctrl-C, writes the report.
In lockstep on the emulated bench a snapshot also holds the bridge's and the emulator's state: a
lost sim is restarted together with a fresh emulator and bridge restored from the same snapshot
(the old bridge has gone to its safe state on losing the sim), so the trial ends as an
uninterrupted one would.

    hail trial uuv_lwv_3kt_hail_demo --bench emulated --timing lockstep

A run directory holds everything: `params/<node>.yaml` (each node can be started on its own with
`ros2 run <pkg> <exe> --ros-args --params-file params/<node>.yaml`), `logs/<node>.log`, `bag/`
(rosbag2 MCAP), `snapshots/`, `report/` and `run.json` (what ran, exit codes, the outcome).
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
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from hail_msgs_py import contract
from hail_msgs_py.env import apply_ros_defaults

from .processes import NodeProcess, WaitTimeout, fastdds_shm_clean, python_module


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


@dataclass
class RunState:
    sim_time_s: float = 0.0
    soc: float = float('nan')
    power_w: float = float('nan')
    events: list = field(default_factory=list)
    alarms: int = 0
    restart_requested: bool = False


RECORDER_LEAD_PERIODS = 2000


class TrialError(RuntimeError):
    pass


def write_params(path: Path, params: dict) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': params}}, sort_keys=False))
    return path


class TrialRunner:
    def __init__(self, opts: TrialOptions):
        from hail_sim.config import load_trial
        self.opts = opts
        self.rt = load_trial(opts.trial, {'fidelity': opts.fidelity} if opts.fidelity else None)
        self.trial_path = str(Path(self.rt.source).resolve())
        self.pure = opts.bench == 'none'
        self.bench_cfg = None
        self.emulated = False
        if not self.pure:
            from hail_hw_bridge.config import load_bench
            self.bench_cfg = load_bench(opts.bench)
            # a bench whose instruments are 'emulator:' resources runs on hail-bench
            self.emulated = 'emulator:' in self.bench_cfg.model_dump_json()
        self.timing = opts.timing or ('asap' if self.pure else 'lockstep')
        if self.pure and self.timing == 'lockstep':
            raise TrialError('lockstep needs a bench (--bench emulated or a bench config)')
        if not self.pure and self.timing not in ('lockstep', 'realtime'):
            raise TrialError(f'timing {self.timing!r}: use lockstep or realtime with a bench')
        if not self.pure and not self.emulated and self.timing == 'lockstep':
            raise TrialError('real instruments cannot run in lockstep: use --timing realtime')
        stamp = dt.datetime.now().strftime('%Y%m%d-%H%M%S')
        self.dir = Path(opts.out) if opts.out else Path('out') / f'{self.rt.trial.name}-{stamp}'
        if self.dir.exists() and any(self.dir.iterdir()):
            raise TrialError(f'run directory {self.dir} exists and is not empty')
        self.dir.mkdir(parents=True, exist_ok=True)
        self.env = dict(os.environ)
        apply_ros_defaults(self.env)
        self.env['PYTHONUNBUFFERED'] = '1'
        self.env.setdefault('ROS_LOG_DIR', str(self.dir / 'logs' / 'ros'))
        self.procs: dict[str, NodeProcess] = {}
        self.state = RunState()
        self.restarts = 0
        self.outcome = 'unknown'
        self.reason = ''
        self.duration = self.opts.duration_s or self.rt.mission.duration

    # -- processes -------------------------------------------------------------------------------
    def _start(self, name: str, args: list[str]) -> NodeProcess:
        log = self.dir / 'logs' / f'{name}.log'
        log.parent.mkdir(parents=True, exist_ok=True)
        p = NodeProcess(args, self.env, name=name, log_path=log, new_session=True).start()
        self.procs[name] = p
        return p

    def _node(self, name: str, module: str, params: dict) -> NodeProcess:
        pf = write_params(self.dir / 'params' / f'{name}.yaml', params)
        return self._start(name, python_module(module, '--ros-args', '--params-file', str(pf)))

    @property
    def lockstep_bench(self) -> bool:
        """Lockstep HAIL (always on the emulated bench): sim, bridge and emulator snapshot together."""
        return not self.pure and self.timing == 'lockstep'

    def _sim_params(self, resume: str = '') -> dict:
        p = {'trial': self.trial_path, 'mode': 'pure' if self.pure else 'hail', 'timing': self.timing,
             'snapshot_dir': str((self.dir / 'snapshots').resolve()),
             'snapshot_period_s': float(self.opts.snapshot_period_s or max(self.duration / 20.0, 1.0)),
             # start only once the recorder, the supervisor and this runner hear the sim, and the
             # bridge and the recorder hear its demands: the bag holds the first period too
             'min_state_subscribers': 3, 'min_demand_subscribers': 2}
        if self.timing == 'lockstep':
            # a starved recorder slows the trial instead of losing messages: 2000 periods of
            # slack, well inside the loop topics' depth of 10 000
            p['recorder_lead_periods'] = RECORDER_LEAD_PERIODS
        if self.opts.fidelity:
            p['fidelity'] = self.opts.fidelity
        if self.opts.duration_s:
            p['duration_s'] = float(self.opts.duration_s)
        if self.timing == 'realtime':
            p['overrun_policy'] = self.opts.overrun_policy
        if self.lockstep_bench:
            p['bridge_state'] = 'required'  # every snapshot holds the bridge's and emulator's state
        if resume:
            p['resume_from'] = resume
        return p

    def _custom_data(self) -> Path:
        from hail_msgs_py.snapshot import config_hash, software_version
        data = {'hail.trial': self.rt.trial.model_dump(mode='json'),
                'hail.vehicle': self.rt.vehicle.model_dump(mode='json'),
                'hail.mission': self.rt.mission.model_dump(mode='json'),
                'hail.cell': self.rt.cell.model_dump(mode='json'),
                'hail.run': {'trial_path': self.trial_path, 'bench': self.opts.bench, 'timing': self.timing,
                             'imperfections':
                             self.opts.imperfections, 'latency_s': self.opts.latency_s,
                             'emulator_seed': self.opts.seed, 'duration_s': self.duration,
                             'fidelity': self.opts.fidelity or self.rt.fidelity,
                             'config_hash': config_hash(self.rt.trial, self.rt.vehicle, self.rt.mission),
                             'hail_sim_version': software_version()}}
        path = self.dir / 'params' / 'bag_custom_data.yaml'
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(yaml.safe_dump(data, sort_keys=False))
        return path

    def _start_emulator(self) -> str:
        """hail-bench; returns its endpoints file."""
        ready = self.dir / 'bench.json'
        ready.unlink(missing_ok=True)  # a restart: the new emulator's ports, not the old ones
        b = self.bench_cfg
        args = ['--ready-file', str(ready), '--imperfections', self.opts.imperfections,
                '--seed', str(self.opts.seed), '--no-pty', '--cell', b.test_cell,
                '--series', str(b.test_series), '--parallel', str(b.test_parallel)]
        if self.timing == 'lockstep':
            args.append('--lockstep')
        if self.opts.latency_s:
            args += ['--latency', f'load={self.opts.latency_s}']
        emu = self._start('bench_emulator', python_module('hail_hw_bridge.emulator', *args))
        emu.wait_for_output(r'"pid"', self.opts.start_timeout_s)
        return str(ready)

    def _start_bridge(self, endpoints: str, restore_from: str = '') -> None:
        params = {'bench': str(Path(self.opts.bench).resolve()) if Path(self.opts.bench).exists()
                  else self.opts.bench, 'emulator_endpoints': endpoints, 'trial': self.trial_path,
                  'lockstep': self.timing == 'lockstep', 'auto_start': True,
                  'fidelity': self.opts.fidelity or ''}  # the sim's I/O period, for the watchdog
        if restore_from:
            params['restore_from'] = restore_from
        br = self._node('bridge', 'hail_hw_bridge.bridge_node', params)
        m = br.wait_for_output(r'HAIL_BRIDGE_(READY|CONFIGURE_FAILED|RESTORE_FAILED|EXIT)',
                               self.opts.start_timeout_s)
        if m.group(1) != 'READY':
            raise TrialError(f'the bridge did not start: {br.output_tail(5)}')

    def start_all(self) -> None:
        t = self.opts.start_timeout_s
        endpoints = self._start_emulator() if self.emulated else ''
        rec = self._node('recorder', 'hail_supervisor.recorder_node', {
            'bag_path': str((self.dir / 'bag').resolve()), 'segment_s': 10.0,
            'custom_data_file': str(self._custom_data().resolve())})
        rec.wait_for_output('recording', t)
        watch = ['sim'] if self.pure else ['sim', 'bridge']
        sup = self._node('supervisor', 'hail_supervisor.supervisor_node', {
            'trial': self.trial_path, 'watch': watch,
            'bridge_node': '' if self.pure else contract.BRIDGE_NODE})
        sup.wait_for_output('supervisor.start', t)
        if not self.pure:
            self._start_bridge(endpoints)
        sim = self._node('sim', 'hail_sim.sim_node', self._sim_params())
        print(json.dumps({'sim_pid': sim.pid}), flush=True)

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
        # its own participant: the same LOCALHOST defaults as the nodes it starts
        ros.init(['hail_trial'], context=self.ctx)
        node = rclpy.create_node('hail_trial_runner', context=self.ctx)

        def on_pack(s):
            self.state.sim_time_s = s.stamp_ns * 1e-9
            self.state.soc = s.soc
            self.state.power_w = s.power_w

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
        print(json.dumps({'sim_pid': self.procs['sim'].pid}), flush=True)

    def _restart_bench(self, snap: Path) -> None:
        """Lockstep: the bridge tripped to its safe state when the sim went (its command
        watchdog) and the emulator's time has run past the snapshot. Both are replaced by fresh
        processes, the bridge restoring itself and the emulator from the snapshot."""
        from hail_msgs_py.snapshot import load_snapshot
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
        node = self._monitor_node()
        executor = SingleThreadedExecutor(context=self.ctx)
        executor.add_node(node)
        interrupted = False
        t0 = time.monotonic()
        try:
            self.start_all()
            if self.opts.progress:
                from tqdm import tqdm
                self.bar = tqdm(total=round(self.duration), unit='sim s', desc=self.rt.trial.name,
                                dynamic_ncols=True)
            sup = self.procs['supervisor']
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
            node.destroy_node()
            self.ctx.try_shutdown()
        ends = [e for e in self.state.events if e.name == 'shutdown.bag']
        if ends and not self.reason:
            self.reason = dict(ends[-1].values).get('reason', ends[-1].message)
        summary = {'trial': self.rt.trial.name, 'outcome': self.outcome, 'reason': self.reason,
                   'bench': self.opts.bench, 'timing': self.timing, 'restarts': self.restarts,
                   'wall_s': time.monotonic() - t0, 'sim_time_s': self.state.sim_time_s,
                   'exit_codes': {n: p.poll() for n, p in self.procs.items()},
                   'events': [[e.level.name, e.name, e.message] for e in self.state.events]}
        sim_result = self._sim_result()
        if sim_result:
            summary['sim'] = sim_result
        bridge_result = self._result_line('bridge', 'HAIL_BRIDGE_EXIT')
        if bridge_result:
            summary['bridge'] = bridge_result
        (self.dir / 'run.json').write_text(json.dumps(summary, indent=2))
        if self.opts.report and (self.dir / 'bag' / 'metadata.yaml').exists():
            from .report import build_report
            out = build_report(self.dir)
            print(f'report: {out / "report.md"}')
        print(f'{self.rt.trial.name}: {self.outcome} ({self.reason}); run directory {self.dir}')
        if interrupted:
            return 130
        return 0 if self.outcome == 'complete' else 3

    def _sim_result(self) -> dict:
        """The last sim process's result line (after restarts, the run that finished)."""
        return self._result_line('sim', 'HAIL_SIM_RESULT')

    def _result_line(self, name: str, tag: str) -> dict:
        proc = self.procs.get(name)
        for line in reversed(proc.lines if proc else []):
            if line.startswith(tag + ' '):
                return json.loads(line.split(' ', 1)[1])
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
                        overrun_policy=args.overrun_policy,
                        progress=not args.no_progress, report=not args.no_report)
    try:
        runner = TrialRunner(opts)
    except Exception as e:  # a bad trial or option: named, nothing started
        print(f'hail trial: {e}', file=sys.stderr)
        return 2
    # Ctrl-C and SIGTERM both take the safe-stop path
    signal.signal(signal.SIGTERM, lambda *_: signal.raise_signal(signal.SIGINT))
    return runner.run()
