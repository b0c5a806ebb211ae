"""Sustained 1 kHz operation of the bridge node against the bench emulator.

    .venv/bin/python bench/bench_bridge_1khz.py [--duration 300] [--bench emulated] [--json out]

Three processes, as in a trial: ``hail-bench`` (realtime mode, seed imperfections), the bridge
lifecycle node (``auto_start``), and a stand-in for the sim that publishes a pack current demand
every 1 ms on absolute deadlines (a UUV-like profile: 111 A +/- ripple on the 7s111p pack) and
collects the feedback. A *missed command* is a demand that got no feedback with its stamp, or
feedback that is not GOOD (a trip, including the watchdog). Reports the counts, the demand ->
feedback latency and the stand-in's wake-up lateness.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time

from hail_msgs_py.manifest import write_manifest

HERE = os.path.dirname(os.path.abspath(__file__))


def pct(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))] if xs else float('nan')


def sim_standin(duration_s: float, period_s: float, out_path: str, priority: int = 0) -> int:
    """The child process: publish demands at 1 kHz, record feedback arrival times.

    Uses the same fast path as the bridge (raw CDR, a wait-set thread for the replies), so the
    stand-in's own rclpy cost does not swamp the shared 2 cores.
    """
    from hail_hw_bridge.cdr import decode_battery_loop, encode_demand
    from hail_hw_bridge.ros_pump import DemandPump
    from hail_msgs_py.ros import RecordPublisher, init
    rclpy = init()

    from hail_msgs_py.contract import DEFAULT_NAMESPACE
    node = rclpy.create_node('hail_bench_sim_standin', namespace=DEFAULT_NAMESPACE)  # the bridge's
    pub = RecordPublisher(node, 'pack_current_demand')
    raw_pub = pub.publisher
    sent: dict[int, float] = {}
    got: dict[int, float] = {}
    health_bad = []
    pc = time.perf_counter

    def on_fb(fields):
        stamp, _v, _i, _t, health = fields
        got[stamp] = pc()
        if health != 1:
            health_bad.append((stamp, health))

    def decode(raw):
        stamp, v, i, t, _status, health = decode_battery_loop(raw)
        return stamp, v, i, t, health

    pump = DemandPump(node, 'pack_feedback', on_fb, decode_raw=decode).start()
    deadline = time.monotonic() + 30
    while pub.subscription_count() < 1 and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.5)                      # let the bridge's reply writer match our reader
    period_ns = int(period_s * 1e9)
    n = int(duration_s / period_s)
    late = []
    import gc
    gc.collect()
    gc.freeze()
    realtime = {}
    if priority > 0:
        from hail_msgs_py.realtime import request_realtime
        realtime = request_realtime(priority, lock_memory=False, freeze_gc=False)
    t0 = pc()
    skipped = 0
    k = -1
    while True:
        k += 1
        if k >= n:
            break
        target = t0 + k * period_s
        now = pc()
        if target > now:
            time.sleep(target - now)       # no busy wait: the 2 cores are shared
        now = pc()
        if now - target > period_s:        # as the sim's realtime loop: skip missed periods,
            behind = int((now - target) / period_s)   # never burst to catch up
            skipped += behind
            k += behind
            if k >= n:
                break
            target = t0 + k * period_s
        late.append(now - target)
        stamp = (k + 1) * period_ns
        current = 111.0 + 40.0 * ((k // 250) % 2) + 5.0 * ((k % 20) / 20.0)
        sent[stamp] = now
        raw_pub.publish(encode_demand(stamp, current))
    drain = time.monotonic() + 2.0
    while len(got) < len(sent) and time.monotonic() < drain:
        time.sleep(0.01)
    lat = [got[s] - t for s, t in sent.items() if s in got]
    missing = [s for s in sent if s not in got]
    res = {
        'sent': len(sent), 'answered': len(got), 'missing': len(missing),
        'not_good': len(health_bad), 'first_not_good': health_bad[:3],
        'missed_commands': len(missing) + len(health_bad),
        'latency_ms': {'median': pct(lat, 0.5) * 1e3, 'p99': pct(lat, 0.99) * 1e3,
                       'p999': pct(lat, 0.999) * 1e3, 'max': max(lat) * 1e3 if lat else None,
                       'mean': statistics.fmean(lat) * 1e3 if lat else None},
        'publish_lateness_ms': {'median': pct(late, 0.5) * 1e3, 'p99': pct(late, 0.99) * 1e3,
                                'max': max(late) * 1e3},
        'wall_s': pc() - t0,
        'standin_skipped_periods': skipped,
        'standin_realtime': realtime,
    }
    with open(out_path, 'w') as f:
        json.dump(res, f)
    pump.destroy()
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def _cpu_s(pid: int, tick: int) -> float:
    with open(f'/proc/{pid}/stat') as f:
        fields = f.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / tick


def one_khz_run(bench: str, tmp: str):
    """A realtime run of the LWV (7s x 111p) at a 1 ms I/O period on ``bench``: the bridge's manifest."""
    import yaml

    from hail_msgs_py.configio import read_yaml, resolve_config
    from hail_supervisor.resolve import resolve_run
    trial = read_yaml(resolve_config('uuv_lwv_3kt_hail_demo', 'trials'))
    trial['sim'].update(fidelity='averaged', averaged_io_period='1 ms')
    path = os.path.join(tmp, 'trial.yaml')
    with open(path, 'w') as f:
        yaml.safe_dump(trial, f)
    return resolve_run(path, bench=bench, timing='realtime')


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument('--duration', type=float, default=300.0)
    ap.add_argument('--period', type=float, default=0.001)
    ap.add_argument('--bench', default='emulated')
    ap.add_argument('--imperfections', default='seed')
    ap.add_argument('--priority', type=int, default=0,
                    help='SCHED_FIFO priority for the emulator, the bridge demand thread and the '
                         'sim stand-in (0 = normal scheduling)')
    ap.add_argument('--nice', type=int, default=-10,
                    help='nice increment for the three processes (the host is shared; 0 = none)')
    ap.add_argument('--watchdog-periods', type=int, default=0,
                    help="bridge watchdog in I/O periods (0 = the bench file's, 50)")
    ap.add_argument('--json')
    ap.add_argument('--role', default='main', help=argparse.SUPPRESS)
    ap.add_argument('--out', help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.role == 'sim':
        return sim_standin(args.duration, args.period, args.out, args.priority)

    from hail_msgs_py.env import DomainLease, apply_ros_defaults, fastdds_profile_path

    tmp = tempfile.mkdtemp(prefix='hail-bench-1khz-')
    lease = DomainLease(prefer=(os.getpid() % 100) + 1)
    env = dict(os.environ)
    env.update({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'ROS_DOMAIN_ID': str(lease.domain_id),
                'FASTRTPS_DEFAULT_PROFILES_FILE': str(fastdds_profile_path()),
                'ROS_LOG_DIR': tmp, 'PYTHONUNBUFFERED': '1'})
    apply_ros_defaults(env)
    ready = os.path.join(tmp, 'bench.json')
    procs = []

    def start(cmd, name):
        def nice():
            if args.nice:
                try:
                    os.nice(args.nice)
                except OSError:
                    pass
        p = subprocess.Popen(cmd, env=env, stdout=open(os.path.join(tmp, name + '.log'), 'w'),
                             stderr=subprocess.STDOUT, preexec_fn=nice)
        procs.append(p)
        return p

    try:
        start([sys.executable, '-m', 'hail_hw_bridge.emulator', '--ready-file', ready,
               '--imperfections', args.imperfections, '--no-pty',
               '--realtime-priority', str(args.priority)], 'emulator')
        t_end = time.monotonic() + 30
        while not os.path.exists(ready) and time.monotonic() < t_end:
            time.sleep(0.05)
        manifest = os.path.join(tmp, 'manifest.json')
        write_manifest(manifest, one_khz_run(args.bench, tmp))
        bridge_result = os.path.join(tmp, 'bridge_result.json')
        bridge = start([sys.executable, '-m', 'hail_hw_bridge.bridge_node', '--ros-args',
                        '-p', f'manifest:={manifest}', '-p', f'emulator_endpoints:={ready}',
                        '-p', 'auto_start:=true', '-p', f'result_file:={bridge_result}',
                        '-p', f'realtime_priority:={args.priority}',
                        '-p', f'watchdog_periods:={args.watchdog_periods}'], 'bridge')
        t_end = time.monotonic() + 60
        blog = os.path.join(tmp, 'bridge.log')
        while time.monotonic() < t_end:
            with open(blog) as f:
                if 'bridge ready' in f.read():
                    break
            time.sleep(0.05)
        tick = os.sysconf('SC_CLK_TCK')
        cpu0 = {'bridge': _cpu_s(bridge.pid, tick), 'emulator': _cpu_s(procs[0].pid, tick)}
        out = os.path.join(tmp, 'sim.json')
        sim = start([sys.executable, __file__, '--role', 'sim', '--duration', str(args.duration),
                     '--period', str(args.period), '--out', out,
                     '--priority', str(args.priority)], 'sim')
        rc = sim.wait(args.duration + 120)
        def threads_cpu(p):
            out = {}
            try:
                for t in os.listdir(f'/proc/{p.pid}/task'):
                    with open(f'/proc/{p.pid}/task/{t}/stat') as f:
                        raw = f.read()
                    name = raw.split('(', 1)[1].rsplit(')', 1)[0]
                    fields = raw.rsplit(')', 1)[1].split()
                    out[name] = out.get(name, 0.0) + (int(fields[11]) + int(fields[12])) / tick
            except OSError:
                pass
            return out
        res_cpu = {'emulator_loop_cpu_s': _cpu_s(procs[0].pid, tick) - cpu0['emulator'],
                   'bridge_loop_cpu_s': _cpu_s(bridge.pid, tick) - cpu0['bridge'],
                   'bridge_threads_cpu_s': threads_cpu(bridge)}
        bridge.send_signal(signal.SIGTERM)
        bridge.wait(30)
        with open(out) as f:
            res = json.load(f)
        log = open(os.path.join(tmp, 'bridge.log')).read()
        res['bridge_exit'] = (json.load(open(bridge_result)) if os.path.exists(bridge_result) else None)
        res['trips'] = [ln for ln in log.splitlines() if 'bridge trip: ' in ln]
        res['sim_rc'] = rc
        res.update(res_cpu)
        n = max(res['answered'], 1)
        res['bridge_cpu_us_per_demand'] = res['bridge_loop_cpu_s'] / n * 1e6
        res['emulator_cpu_us_per_demand'] = res['emulator_loop_cpu_s'] / n * 1e6
        res['duration_s'] = args.duration
        res['bench'] = args.bench
        res['priority'] = args.priority
        res['nice'] = args.nice
        res['watchdog_periods'] = args.watchdog_periods or 50
        ready_line = [ln for ln in log.splitlines() if 'bridge ready: ' in ln]
        res['bridge_ready'] = json.loads(ready_line[0].split('bridge ready: ', 1)[1]) if ready_line else None
        with open(ready) as f:
            res['emulator_realtime'] = json.load(f).get('realtime')
        res['load_avg'] = os.getloadavg()
        res['logs'] = tmp
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(15)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        lease.release()
    print(json.dumps(res, indent=2))
    if args.json:
        with open(args.json, 'w') as f:
            json.dump(res, f, indent=2)
    return 0 if res['missed_commands'] == 0 else 1


if __name__ == '__main__':
    sys.exit(main())
