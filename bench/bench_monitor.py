"""Remote monitoring figures (issue 7): how soon `hail monitor` shows a running trial, and how
long an operator command takes to be confirmed by the node, against one telemetry period.

    python bench/bench_monitor.py [monitors] [commands]     # defaults 5 and 20

Runs a realtime emulated-bench trial (telemetry every 20 ms of wall time), starts `hail monitor
--format json` that many times (time from the process start to the first frame with the sim's
pack state and the trial state), then sends pause/resume pairs from an in-process client
(request to confirmation, via the supervisor to the sim), and ends the trial with a safe stop.
Everything on loopback, in a ROS domain of its own.
"""

import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

from hail_msgs_py.env import DomainLease, apply_ros_defaults
from hail_supervisor.processes import NodeProcess


def main() -> int:
    n_monitors = int(sys.argv[1]) if len(sys.argv) > 1 else 5
    n_commands = int(sys.argv[2]) if len(sys.argv) > 2 else 20
    lease = DomainLease()
    os.environ['ROS_DOMAIN_ID'] = str(lease.domain_id)
    apply_ros_defaults()
    env = dict(os.environ)
    out = Path(tempfile.mkdtemp(prefix='hail-bench-monitor-')) / 'run'
    hail = [sys.executable, '-m', 'hail_supervisor.cli']
    trial = NodeProcess([*hail, 'trial', 'uuv_lwv_3kt_demo', '--bench', 'emulated', '--timing', 'realtime',
                         '--fidelity', 'averaged', '--duration', '600', '--out', str(out), '--no-progress',
                         '--domain', str(lease.domain_id)],  # this bench's domain, not a leased one
                        env, name='trial').start()
    shown = []
    start = time.monotonic()
    try:
        sim_log = out / 'logs' / 'sim.log'
        while not (sim_log.exists() and 'periods' in sim_log.read_text()):
            if trial.poll() is not None or time.monotonic() - start > 120:
                raise SystemExit(f'the trial did not start:\n{trial.output_tail()}')
            time.sleep(0.1)
        time.sleep(2.0)  # past the start-up grace period
        for _ in range(n_monitors):
            t0 = time.monotonic()
            mon = NodeProcess([*hail, 'monitor', '--format', 'json', '--rate', '20'], env,
                              name='monitor').start()
            while True:
                frames = [json.loads(x) for x in mon.output().splitlines() if x.startswith('{"trial"')]
                ok = [f for f in frames if f['packs'].get('sim') and f['state'] == 'running']
                if ok:
                    shown.append((time.monotonic() - t0, ok[0]['first_data_s']))
                    break
                if time.monotonic() - t0 > 60:
                    raise SystemExit('a monitor showed nothing within 60 s')
                time.sleep(0.01)
            mon.stop()
        latencies = command_latencies(n_commands)
    finally:
        stop = NodeProcess([*hail, 'command', 'safe-stop'], env, name='safe-stop').start()
        stop.wait_exit(60)
        trial.wait_exit(120)
        trial.stop()
    state_s = [a for a, _ in shown]
    data_s = [b for _, b in shown]
    print(f'monitor shows the running trial (state and pack): median {statistics.median(state_s):.2f} s, '
          f'max {max(state_s):.2f} s over {len(shown)} starts; first pack data median '
          f'{statistics.median(data_s):.2f} s')
    for name, xs in latencies.items():
        xs = sorted(x * 1e3 for x in xs)
        print(f'{name}: confirmed after median {statistics.median(xs):.1f} ms, p90 '
              f'{xs[int(0.9 * (len(xs) - 1))]:.1f} ms, max {xs[-1]:.1f} ms ({len(xs)} commands; '
              f'telemetry period 20 ms)')
    print(f'run directory: {out}')
    return 0


def command_latencies(n: int) -> dict[str, list[float]]:
    from hail_supervisor.monitor_node import BackgroundNode, OperatorClient
    graph = BackgroundNode('bench_operator').start()
    op = OperatorClient(graph.node)
    got = {'pause': [], 'resume': []}
    try:
        op.call('pause')  # the first call also matches the clients
        op.call('resume')
        for _ in range(n):
            for cmd in ('pause', 'resume'):
                ok, msg, dt = op.call(cmd)
                if not ok:
                    raise SystemExit(f'{cmd} failed: {msg}')
                got[cmd].append(dt)
                time.sleep(0.2)
    finally:
        graph.close()
    return got


if __name__ == '__main__':
    sys.exit(main())
