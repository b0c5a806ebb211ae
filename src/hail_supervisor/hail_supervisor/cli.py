"""hail: run trials and build reports.

    hail trial <trial.yaml|name> [--bench emulated|none|<bench>] [--timing lockstep|realtime] [--out DIR]
               [--domain N] [--namespace NS]
    hail manifest <trial.yaml|name> [same options] [--out manifest.json]
    hail report <run dir>
    hail monitor [--format live|json] [--exit-on-end] [--domain N] [--namespace NS]
    hail command pause|resume|snapshot|safe-stop [--domain N] [--namespace NS]
"""

from __future__ import annotations

import argparse
import sys
import time

from hail_msgs_py.contract import DEFAULT_NAMESPACE


def main(argv=None) -> int:
    t0 = time.monotonic()  # the monitor reports how long it took to show data
    ap = argparse.ArgumentParser(prog='hail', description='HAIL trials and reports')
    sub = ap.add_subparsers(dest='cmd', required=True)
    t = sub.add_parser('trial', help='run a trial (nodes as processes), record a bag, write a report')
    _run_arguments(t)
    t.add_argument('--out', help='run directory (default out/<trial>-<time>)')
    t.add_argument('--no-progress', action='store_true')
    t.add_argument('--no-report', action='store_true')
    mf = sub.add_parser('manifest', help='resolve and check a run without starting it; write its manifest '
                        '(to start the nodes by hand with ros2 run)')
    _run_arguments(mf)
    mf.add_argument('--out', default='manifest.json', help='the file to write (default manifest.json)')
    from .monitor_node import add_arguments
    add_arguments(sub)
    r = sub.add_parser('report', help='build the report of a run directory')
    r.add_argument('run_dir')
    args = ap.parse_args(argv)
    if args.cmd == 'trial':
        from .trial import main_trial
        return main_trial(args)
    if args.cmd == 'manifest':
        return _write_manifest(args)
    if args.cmd == 'monitor':
        from .monitor_node import run_monitor
        return run_monitor(args, t0)
    if args.cmd == 'command':
        from .monitor_node import run_command
        return run_command(args)
    from .report import build_report
    out = build_report(args.run_dir)
    print(f'report: {out / "report.md"}')
    return 0


def _run_arguments(t) -> None:
    """What resolves a run (hail_supervisor.resolve): the same for `trial` and `manifest`."""
    t.add_argument('trial', help='trial name (config/trials) or YAML path')
    t.add_argument('--bench', default='emulated',
                   help="'emulated' (hail-bench), 'none' (pure simulation) or a bench config")
    t.add_argument('--timing', choices=['lockstep', 'realtime', 'asap'], default=None)
    t.add_argument('--duration', type=float, help='sim seconds to run (default: the mission)')
    t.add_argument('--fidelity', choices=['switching', 'averaged'])
    t.add_argument('--imperfections', choices=['ideal', 'seed'], default='ideal',
                   help="emulated bench: an ideal one, or the seed's instrument errors")
    t.add_argument('--latency', type=float, default=0.0, help='emulated load latency, s (GPIB: 0.25)')
    t.add_argument('--seed', type=int, default=1, help='emulator noise seed')
    t.add_argument('--snapshot-period', type=float, default=0.0, help='sim seconds between snapshots')
    t.add_argument('--overrun-policy', choices=['continue', 'hold', 'trip'], default='trip',
                   help='realtime: what a late tick does (default trip: the trial fails)')
    t.add_argument('--namespace', default=DEFAULT_NAMESPACE,
                   help=f'ROS namespace of every node, topic and service (default {DEFAULT_NAMESPACE}; '
                   '/clock and /diagnostics stay global)')
    t.add_argument('--domain', type=int, default=None, metavar='N',
                   help='ROS_DOMAIN_ID 0..101 (default: trial: lease a free one, held for the run; '
                   'manifest: none recorded)')


def _write_manifest(args) -> int:
    from hail_msgs_py.manifest import write_manifest

    from .resolve import resolve_run
    try:
        m = resolve_run(args.trial, bench=args.bench, timing=args.timing or '', fidelity=args.fidelity,
                        duration_s=args.duration, imperfections=args.imperfections, latency_s=args.latency,
                        seed=args.seed, snapshot_period_s=args.snapshot_period,
                        overrun_policy=args.overrun_policy, namespace=args.namespace,
                        domain_id=args.domain)
    except (ValueError, FileNotFoundError) as e:  # ConfigError is a ValueError: named, nothing written
        print(f'hail manifest: {e}', file=sys.stderr)
        return 2
    print(write_manifest(args.out, m))
    return 0


if __name__ == '__main__':
    sys.exit(main())
