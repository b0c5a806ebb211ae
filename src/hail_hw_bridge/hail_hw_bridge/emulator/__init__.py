"""The bench emulator (``hail-bench``): a DC load, DC supply, DAQ and logger on loopback/ptys.

Run ``python -m hail_hw_bridge.emulator --help``. On start it prints one JSON line with its pid and
endpoints (TCP ports on 127.0.0.1 and pty paths); SIGTERM/SIGINT stop it cleanly. With
``--manifest <run>/manifest.json`` the test pack and the emulator settings (imperfections, seed,
lockstep, load latency) are the run's, as `hail trial` starts it; options given besides override.
``--state-file PATH``: the instruments' own state (load input, setpoint and current, supply output,
pack), rewritten atomically every 0.25 s and at exit. Started by `hail trial` (HAIL_PARENT_PID), it
gets SIGHUP when the runner dies, however it dies: it then serves on until the bridge has closed
its links (having made the load safe), at most ``--linger`` seconds, and exits.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys

LINGER_S = 5.0  # the bridge's safe state takes well under a second on loopback

def _kv(items: list[str], cast) -> dict:
    out = {}
    for it in items or []:
        k, sep, v = it.partition('=')
        if not sep:
            raise SystemExit(f'expected NAME=VALUE, got {it!r}')
        out[k.strip().lower()] = cast(v)
    return out


# A run's emulator (hail-bench --manifest) asks for SCHED_FIFO at this priority, below the sim's
# deadline thread (80) and its executor (79): it stands for instruments that have processors of
# their own, so a host's load must not starve it past the bridge's reply timeouts (500 ms on the
# emulated bench). Measured (#15), the emulator at normal priority beside a fresh-clone CI and a
# CPU hog: a 1 h realtime trial tripped at 761 s, a lockstep protocol after 40 s, each on "load:
# no reply within 500 ms". Granted only where the host allows it (root or CAP_SYS_NICE).
EMULATOR_PRIORITY = 70


def _manifest_defaults(path: str) -> dict:
    """The emulator's part of a run manifest, as argument defaults."""
    from hail_msgs_py.manifest import load_manifest
    try:
        m = load_manifest(path)
    except (ValueError, FileNotFoundError) as e:
        raise SystemExit(f'hail-bench: --manifest {path}: {e}') from None
    if m.test_pack is None or m.emulator is None:
        raise SystemExit(f'hail-bench: --manifest {path}: the run has no emulated bench')
    emu, tp = m.emulator, m.test_pack
    load = m.bench.config['load'] if m.bench is not None else {}
    # the load answers as the bench's dialect, its mainframe holds the bench's module
    persona = {'load_persona': load['dialect']} if load.get('dialect') else {}
    supply = (m.bench.config.get('supply') if m.bench is not None else None) or {}
    return {'cell': tp.cell, 'series': tp.series, 'parallel': tp.parallel, 'seed': emu.seed,
            'supply_connection': supply.get('connection', 'blocking_diode'),
            'imperfections': emu.imperfections, 'lockstep': emu.lockstep,
            'latency': [f'load={emu.latency_s}'] if emu.latency_s else [],
            'load_leftover': emu.load_leftover, 'load_modules': max(1, load.get('channel', 1)),
            'soc': emu.soc, 'temperature': emu.temperature_c,
            'realtime_priority': EMULATOR_PRIORITY,
            **persona}


def parse_args(argv=None):
    from hail_msgs_py.manifest import EMULATOR_START_SOC
    from .bench import LEFTOVER_FUNCTIONS
    from .frontends import LOAD_PERSONAS, SUPPLY_PERSONAS

    p = argparse.ArgumentParser(prog='hail-bench', description=__doc__)
    p.add_argument('--manifest', help="a run manifest: the run's test pack and emulator settings")
    p.add_argument('--load-persona', default='hp6060b', choices=LOAD_PERSONAS,
                   help="the load's SCPI dialect (with --manifest: the bench's load.dialect)")
    p.add_argument('--supply-persona', default='generic', choices=SUPPLY_PERSONAS)
    p.add_argument('--port', action='append', default=[],
                   help='NAME=PORT (load, bk8500, supply, daq, logger, control); 0 = ephemeral')
    p.add_argument('--latency', action='append', default=[],
                   help='NAME=SECONDS, e.g. load=0.25 (GPIB-like)')
    p.add_argument('--load-leftover', default='fixed', choices=('fixed', *LEFTOVER_FUNCTIONS),
                   help='the load starts with this function left set by a previous user (#14)')
    p.add_argument('--load-modules', type=int, default=1,
                   help='modules in the load mainframe (N3300A); --load-module selects one at start')
    p.add_argument('--load-module', type=int, default=1, help='the module selected at start')
    p.add_argument('--supply-connection', default='blocking_diode',
                   choices=('blocking_diode', 'parallel'),
                   help='the supply wired through a blocking diode (default, the shipped emulated '
                   "bench) or straight across the pack (a crowbar OVP trip then shorts the pack)")
    p.add_argument('--no-pty', action='store_true')
    p.add_argument('--lockstep', action='store_true', help='time advances only by EMUL:TIME')
    p.add_argument('--seed', type=int, default=1)
    p.add_argument('--imperfections', choices=('ideal', 'seed'), default='ideal')
    p.add_argument('--cell', default='cgr18650a', help='test-pack cell parameter set (the seed\'s)')
    p.add_argument('--series', type=int, default=5)
    p.add_argument('--parallel', type=int, default=1)
    p.add_argument('--soc', type=float, default=EMULATOR_START_SOC)
    p.add_argument('--temperature', type=float, default=25.0)
    p.add_argument('--ambient', type=float, default=25.0)
    p.add_argument('--logger-period', type=float, default=2.0)
    p.add_argument('--ready-file', help='also write the endpoint JSON here (atomically)')
    p.add_argument('--state-file', help='rewrite the instruments\' state here every 0.25 s and at exit '
                   '(JSON, atomically)')
    p.add_argument('--linger', type=float, default=LINGER_S,
                   help='on SIGHUP (its controller died): serve until the instrument links close, '
                   'at most this many seconds')
    p.add_argument('--realtime-priority', type=int, default=0,
                   help='ask for SCHED_FIFO at this priority (0 = do not ask; with --manifest: '
                   f'{EMULATOR_PRIORITY})')
    known, _ = p.parse_known_args(argv)
    if known.manifest:
        p.set_defaults(**_manifest_defaults(known.manifest))
    return p.parse_args(argv)


def main(argv=None) -> int:
    from hail_msgs_py.lifeline import die_with_parent
    die_with_parent(signal.SIGHUP)  # `hail trial` died: linger below, as a real instrument would
    args = parse_args(argv)
    from .bench import Bench, BenchConfig
    from .server import EmulatorServer

    cfg = BenchConfig(cell=args.cell, n_series=args.series, m_parallel=args.parallel,
                      soc=args.soc, temperature_c=args.temperature, ambient_c=args.ambient,
                      seed=args.seed, imperfections=args.imperfections,
                      logger_period_s=args.logger_period, lockstep=args.lockstep,
                      supply_connection=args.supply_connection)
    bench = Bench(cfg)
    bench.load.function = args.load_leftover
    bench.load.modules = args.load_modules
    bench.load.selected_channel = args.load_module
    if not 1 <= args.load_module <= args.load_modules:
        raise SystemExit(f'hail-bench: --load-module {args.load_module} is not one of the '
                         f'{args.load_modules} modules (--load-modules)')
    server = EmulatorServer(bench, load_persona=args.load_persona,
                            supply_persona=args.supply_persona, ports=_kv(args.port, int),
                            pty=not args.no_pty, latency=_kv(args.latency, float),
                            state_file=args.state_file)

    def on_signal(signum, frame):
        server.request_stop(signal.Signals(signum).name)

    def on_hangup(signum, frame):
        server.request_linger('SIGHUP (its controller died)', args.linger)

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGHUP, on_hangup)
    described = server.describe()
    if args.realtime_priority > 0:
        from hail_msgs_py.realtime import request_realtime
        described['realtime'] = request_realtime(args.realtime_priority, lock_memory=False,
                                                 freeze_gc=False)
    info = json.dumps(described)
    if args.ready_file:
        import os
        tmp = args.ready_file + '.tmp'
        with open(tmp, 'w') as f:
            f.write(info + '\n')
        os.replace(tmp, args.ready_file)
    print(info, flush=True)
    reason = 'error'
    try:
        reason = server.run()
    finally:
        server.write_state(stopped=reason)
        server.close()
    print(json.dumps({'stopped': reason}), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
