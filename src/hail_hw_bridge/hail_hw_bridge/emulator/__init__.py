"""The bench emulator (``hail-bench``): a DC load, DC supply, DAQ and logger on loopback/ptys.

Run ``python -m hail_hw_bridge.emulator --help``. On start it prints one JSON line with its pid and
endpoints (TCP ports on 127.0.0.1 and pty paths); SIGTERM/SIGINT stop it cleanly. With
``--manifest <run>/manifest.json`` the test pack and the emulator settings (imperfections, seed,
lockstep, load latency) are the run's, as `hail trial` starts it; options given besides override.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys


def _kv(items: list[str], cast) -> dict:
    out = {}
    for it in items or []:
        k, sep, v = it.partition('=')
        if not sep:
            raise SystemExit(f'expected NAME=VALUE, got {it!r}')
        out[k.strip().lower()] = cast(v)
    return out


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
    return {'cell': tp.cell, 'series': tp.series, 'parallel': tp.parallel, 'seed': emu.seed,
            'imperfections': emu.imperfections, 'lockstep': emu.lockstep,
            'latency': [f'load={emu.latency_s}'] if emu.latency_s else []}


def parse_args(argv=None):
    from .frontends import LOAD_PERSONAS, SUPPLY_PERSONAS

    p = argparse.ArgumentParser(prog='hail-bench', description=__doc__)
    p.add_argument('--manifest', help="a run manifest: the run's test pack and emulator settings")
    p.add_argument('--load-persona', default='n3300a', choices=LOAD_PERSONAS)
    p.add_argument('--supply-persona', default='generic', choices=SUPPLY_PERSONAS)
    p.add_argument('--port', action='append', default=[],
                   help='NAME=PORT (load, bk8500, supply, daq, logger, control); 0 = ephemeral')
    p.add_argument('--latency', action='append', default=[],
                   help='NAME=SECONDS, e.g. load=0.25 (GPIB-like)')
    p.add_argument('--no-pty', action='store_true')
    p.add_argument('--lockstep', action='store_true', help='time advances only by EMUL:TIME')
    p.add_argument('--seed', type=int, default=1)
    p.add_argument('--imperfections', choices=('ideal', 'seed'), default='ideal')
    p.add_argument('--cell', default='cgr18650a', help='test-pack cell parameter set (the seed\'s)')
    p.add_argument('--series', type=int, default=5)
    p.add_argument('--parallel', type=int, default=1)
    p.add_argument('--soc', type=float, default=0.85)
    p.add_argument('--temperature', type=float, default=25.0)
    p.add_argument('--ambient', type=float, default=25.0)
    p.add_argument('--logger-period', type=float, default=2.0)
    p.add_argument('--ready-file', help='also write the endpoint JSON here (atomically)')
    p.add_argument('--realtime-priority', type=int, default=0,
                   help='ask for SCHED_FIFO at this priority (0 = do not ask)')
    known, _ = p.parse_known_args(argv)
    if known.manifest:
        p.set_defaults(**_manifest_defaults(known.manifest))
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    from .bench import Bench, BenchConfig
    from .server import EmulatorServer

    cfg = BenchConfig(cell=args.cell, n_series=args.series, m_parallel=args.parallel,
                      soc=args.soc, temperature_c=args.temperature, ambient_c=args.ambient,
                      seed=args.seed, imperfections=args.imperfections,
                      logger_period_s=args.logger_period, lockstep=args.lockstep)
    bench = Bench(cfg)
    server = EmulatorServer(bench, load_persona=args.load_persona,
                            supply_persona=args.supply_persona, ports=_kv(args.port, int),
                            pty=not args.no_pty, latency=_kv(args.latency, float))

    def on_signal(signum, frame):
        server.request_stop(signal.Signals(signum).name)

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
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
    try:
        reason = server.run()
    finally:
        server.close()
    print(json.dumps({'stopped': reason}), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
