"""hail: run trials and build reports.

    hail trial <trial.yaml|name> [--bench emulated|none|<bench>] [--timing lockstep|realtime] [--out DIR]
               [--domain N] [--namespace NS]
    hail trial --resume RUN_DIR     # a trial whose runner died, on from its last complete snapshot
    hail manifest <trial.yaml|name> [same options] [--out manifest.json]
    hail report <run dir>
    hail export <run dir> [--format csv|parquet] [--source hail|logger|sim ...] [--out DIR]   # BDF
    hail compare <run dir> <run dir> ... [--out DIR] [--allow-different-missions]
    hail monitor [--format live|json] [--exit-on-end] [--domain N] [--namespace NS]
    hail command pause|resume|snapshot|safe-stop [--domain N] [--namespace NS]
    hail faults [--only NAME ...] [--quick] [--out DIR] [--list]
    hail protocol <bench> "<steps>" | --file F [--period S] [--out DIR]   # PyBaMM experiment strings
    hail characterize <bench> [--rate C/10] [--charge-rate C/2] [--pulses 9] [--print]  # OCV, pulses
    hail fit <run dir> [--name N] [--out F.yaml] [--capacity-ah Q]        # 2-RC cell model -> pack YAML
    hail sweep <sweep.yaml|name> [--out DIR] [--backend local|ray] [--ray-address auto|ray://HOST:10001]
               [--workers N] [--check N]   # design sweep
"""

from __future__ import annotations

import argparse
import sys
import time

from hail_msgs_py.contract import DEFAULT_NAMESPACE
from hail_msgs_py.manifest import EMULATOR_START_SOC


def main(argv=None) -> int:
    t0 = time.monotonic()  # the monitor reports how long it took to show data
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ['faults']:  # its own parser (hail faults --help)
        from .faults import main as faults_main
        return faults_main(argv[1:])
    ap = argparse.ArgumentParser(prog='hail', description='HAIL trials and reports')
    sub = ap.add_subparsers(dest='cmd', required=True)
    t = sub.add_parser('trial', help='run a trial (nodes as processes), record a bag, write a report')
    _run_arguments(t, trial_optional=True)
    t.add_argument('--out', help='run directory (default out/<trial>-<time>)')
    t.add_argument('--resume', metavar='RUN_DIR',
                   help='continue the trial of RUN_DIR, whose runner died, from its last complete snapshot '
                   '(lockstep or a pure simulation; its manifest, no other run options needed)')
    t.add_argument('--no-progress', action='store_true')
    t.add_argument('--no-report', action='store_true')
    mf = sub.add_parser('manifest', help='resolve and check a run without starting it; write its manifest '
                        '(to start the nodes by hand with ros2 run)')
    _run_arguments(mf)
    mf.add_argument('--out', default='manifest.json', help='the file to write (default manifest.json)')
    from .monitor_node import add_arguments
    add_arguments(sub)
    sub.add_parser('faults', help='the bench-safety fault campaign on the emulated bench '
                   '(hail faults --help)')
    from .protocols import add_arguments as protocol_arguments
    protocol_arguments(sub)
    from .fit import add_arguments as fit_arguments
    fit_arguments(sub)
    r = sub.add_parser('report', help='build the report of a run directory')
    r.add_argument('run_dir')
    ex = sub.add_parser('export', help="a run's series in the Battery Data Format (CSV or Parquet, "
                        'with metadata)')
    ex.add_argument('run_dir')
    ex.add_argument('--format', choices=['csv', 'parquet'], default='csv')
    ex.add_argument('--source', action='append', choices=['hail', 'logger', 'sim'],
                    help='repeatable; default every one the run has: hail (the bridge\'s pack feedback), '
                    'logger, sim')
    ex.add_argument('--out', help='folder for the files (default <run dir>/bdf)')
    cp = sub.add_parser('compare', help='candidate runs against the first run\'s simulation and each other')
    cp.add_argument('runs', nargs='+', metavar='run_dir')
    cp.add_argument('--out', default='out/compare', help='folder for the report (default out/compare)')
    cp.add_argument('--allow-different-missions', action='store_true')
    sw = sub.add_parser('sweep', help='a design sweep: packs x vehicles x missions through the averaged '
                        'plant, batched (table, plots; docs/sweeps.md)')
    sw.add_argument('sweep', help='sweep name (config/sweeps) or YAML path')
    sw.add_argument('--out', help="results folder (default the sweep's output.dir)")
    sw.add_argument('--backend', default='local', help="where the cases run: local (this machine's "
                    'cores, the default) or ray (Ray actors, docs/sweeps.md)')
    sw.add_argument('--ray-address', metavar='ADDRESS', help='ray: a running cluster, auto (this node '
                    "joined one with ray start) or ray://HOST:10001 (Ray Client); default: a Ray instance "
                    'of this machine, on loopback')
    sw.add_argument('--workers', type=int, default=None, help='local: threads (default: the cores); '
                    "ray: actors, one CPU each (default: the cluster's free CPUs)")
    sw.add_argument('--check', type=int, default=0, metavar='N',
                    help="re-run N sampled cases at the reference step (the trials' averaged plant) and "
                    'report the errors; exit 1 if an energy error exceeds the bound')
    sw.add_argument('--no-progress', action='store_true')
    sw.add_argument('--no-plots', action='store_true')
    args = ap.parse_args(argv)
    if args.cmd == 'sweep':
        return _sweep(args)
    if args.cmd == 'trial':
        if not args.trial and not args.resume:
            t.error('a trial (name or YAML path) or --resume RUN_DIR is needed')
        from .trial import main_trial
        return main_trial(args, _given(ap, t, argv) if args.resume else None)
    if args.cmd == 'manifest':
        return _write_manifest(args)
    if args.cmd == 'monitor':
        from .monitor_node import run_monitor
        return run_monitor(args, t0)
    if args.cmd == 'protocol':
        from .protocols import main_protocol
        return main_protocol(args)
    if args.cmd == 'characterize':
        from .protocols import main_characterize
        return main_characterize(args)
    if args.cmd == 'fit':
        from .fit import main_fit
        return main_fit(args)
    if args.cmd == 'command':
        from .monitor_node import run_command
        return run_command(args)
    if args.cmd == 'export':
        from .export import main_export
        return main_export(args)
    if args.cmd == 'compare':
        from .compare import main_compare
        return main_compare(args)
    from .report import build_report
    out = build_report(args.run_dir)
    print(f'report: {out / "report.md"}')
    return 0


def _given(ap, sub, argv) -> dict:
    """The options of subcommand parser ``sub`` given on the command line (dest -> value), the
    defaults left out: argv parsed again with every default suppressed."""
    saved = [(a, a.default) for a in sub._actions]
    try:
        for a, _ in saved:
            a.default = argparse.SUPPRESS
        given = vars(ap.parse_args(argv))
    finally:
        for a, d in saved:
            a.default = d
    return {k: v for k, v in given.items() if k not in ('cmd', 'resume', 'no_progress', 'no_report')}


def _run_arguments(t, trial_optional: bool = False) -> None:
    """What resolves a run (hail_supervisor.resolve): the same for `trial` and `manifest`."""
    t.add_argument('trial', help='trial name (config/trials) or YAML path',
                   **({'nargs': '?'} if trial_optional else {}))
    t.add_argument('--bench', default='emulated',
                   help="'emulated' (hail-bench), 'none' (pure simulation) or a bench config")
    t.add_argument('--timing', choices=['lockstep', 'realtime', 'asap'], default=None)
    t.add_argument('--duration', type=float, help='sim seconds to run (default: the mission)')
    t.add_argument('--fidelity', choices=['switching', 'averaged'])
    t.add_argument('--imperfections', choices=['ideal', 'seed'], default='ideal',
                   help="emulated bench: an ideal one, or the seed's instrument errors")
    t.add_argument('--latency', type=float, default=0.0, help='emulated load latency, s (GPIB: 0.25)')
    t.add_argument('--seed', type=int, default=1, help='emulator noise seed')
    t.add_argument('--emulator-leftover', default='fixed', metavar='FUNCTION',
                   help="emulated bench: the load starts with this function left set by a previous "
                   "user (short, transient, list, battery, ocp; default fixed: none)")
    t.add_argument('--emulator-soc', type=float, default=EMULATOR_START_SOC, metavar='SOC',
                   help="emulated bench: the test pack's SOC at start (default 0.85; the run manifest's "
                   'emulator.soc)')
    t.add_argument('--snapshot-period', type=float, default=0.0, help='sim seconds between snapshots')
    t.add_argument('--overrun-policy', choices=['continue', 'hold', 'trip', 'budget'], default='budget',
                   help='realtime: what a late tick does (default budget: trips only on a hold of '
                   'the load\'s set point over 1 s or a lateness charge error over 0.1 %% of the '
                   'charge; trip: one tick 50 ms late fails the trial)')
    t.add_argument('--block', type=int, default=None, metavar='N',
                   help='realtime HAIL: stream the exchange in blocks of N I/O periods (default: '
                   'the trial\'s sim.block_samples, 1 = one exchange a period)')
    t.add_argument('--namespace', default=DEFAULT_NAMESPACE,
                   help=f'ROS namespace of every node, topic and service (default {DEFAULT_NAMESPACE}; '
                   '/clock and /diagnostics stay global)')
    t.add_argument('--inject', action='append', default=[], metavar="'T:EMUL:...'",
                   help="emulated bench: send this emulator command at sim time T s (repeatable), "
                        "e.g. '15:EMUL:FAULT:STUCK ON'")
    t.add_argument('--domain', type=int, default=None, metavar='N',
                   help='ROS_DOMAIN_ID 0..101 (default: trial: lease a free one, held for the run; '
                   'manifest: none recorded)')


def _sweep(args) -> int:
    from hail_sim.sweep import (ENERGY_ERROR_BOUND, check_cases, load_sweep, make_backend, run_sweep,
                                write_check)
    from hail_sim.sweep_ray import SweepBackendError  # no Ray import: that is in its backend
    try:
        if args.ray_address and args.backend != 'ray':
            raise ValueError('--ray-address is for --backend ray')
        sweep = load_sweep(args.sweep)
        options = {'address': args.ray_address} if args.ray_address else {}
        backend = make_backend(args.backend, args.workers, **options)
    except (ValueError, FileNotFoundError, ImportError) as e:  # ConfigError is a ValueError; Ray missing
        print(f'hail sweep: {e}', file=sys.stderr)
        return 2
    with backend:
        try:
            res = run_sweep(sweep, args.out, backend, progress=False if args.no_progress else None,
                            plots=False if args.no_plots else None)
        except SweepBackendError as e:  # Ray: a case failed in a worker (named), no cluster
            print(f'hail sweep: {e}', file=sys.stderr)
            return 1
    rate = f', {res.ran / res.wall_s:.1f} cases/s' if res.ran and res.wall_s > 0 else ''
    print(f'{len(res.rows)} cases: {res.ran} run in {res.wall_s:.1f} s{rate}, {res.cached} from the cache')
    for p in res.paths:
        print(f'  {p}')
    if not args.check:
        return 0
    rows = check_cases(sweep, res.rows, args.check, args.workers)
    print(f'check: {len(rows)} cases at the reference step (energy bound {100 * ENERGY_ERROR_BOUND:g} %): '
          f'{write_check(rows, res.out_dir)}')
    for r in rows:
        print(f"  case {r['case']} {r['vehicle']} {r['n_series']}s{r['m_parallel']}p: energy "
              f"{r['energy_wh']:.3f} / {r['reference_energy_wh']:.3f} Wh ({100 * r['energy_error']:+.4f} %), "
              f"endurance {r['endurance_error_s']:+.1f} s, end SOC {r['end_soc_error']:+.2e}"
              f"{'' if r['ok'] else '  OVER THE BOUND'}")
    worst = max(abs(r['energy_error']) for r in rows) if rows else 0.0
    print(f'  largest energy error {100 * worst:.4f} %')
    return 0 if all(r['ok'] for r in rows) else 1


def _write_manifest(args) -> int:
    from hail_msgs_py.manifest import write_manifest

    from .resolve import resolve_run
    try:
        m = resolve_run(args.trial, bench=args.bench, timing=args.timing or '', fidelity=args.fidelity,
                        duration_s=args.duration, imperfections=args.imperfections, latency_s=args.latency,
                        seed=args.seed, snapshot_period_s=args.snapshot_period,
                        overrun_policy=args.overrun_policy, namespace=args.namespace,
                        domain_id=args.domain, emulator_leftover=args.emulator_leftover,
                        emulator_soc=args.emulator_soc, block_samples=args.block)
    except (ValueError, FileNotFoundError) as e:  # ConfigError is a ValueError: named, nothing written
        print(f'hail manifest: {e}', file=sys.stderr)
        return 2
    print(write_manifest(args.out, m))
    return 0


if __name__ == '__main__':
    sys.exit(main())
