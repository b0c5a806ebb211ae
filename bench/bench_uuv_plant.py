"""UUV plant speed: ns per plant step, real-time factor, scaling with mission length, memory.

    .venv/bin/python bench/bench_uuv_plant.py            # scaling sweep + 12 h averaged (about 1 min)
    .venv/bin/python bench/bench_uuv_plant.py --full     # also a full 12 h switching mission (minutes)
    .venv/bin/python bench/bench_uuv_plant.py --json out.json

Each measurement runs the plant through the same path the CLI uses (``make_plant(...).advance_io_period`` in
chunks, decimated series kept), on one thread, after a warm-up call (numba compile excluded).
Memory: peak Python-heap growth (tracemalloc) and process max RSS after each run; nothing per step
or per period is kept, so both stay flat as the mission length grows.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import time
import tracemalloc

from hail_sim import sim
from hail_sim.config import load_trial
from hail_sim.vehicles import make_plant

TRIAL = 'uuv_lwv_3kt_12h'
TARGET_SWITCHING_NS = 1e9 * 11e-6 / 100.0  # 100x faster than real time at 11 us = 110 ns per step


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def measure(rt, fidelity: str, seconds: float, decimation_s: float = 60.0) -> dict:
    tracemalloc.start()
    t0 = time.perf_counter()
    res = sim.run(rt, fidelity, duration_s=seconds, progress=False, chunk_s=10.0, decimation_s=decimation_s)
    wall = time.perf_counter() - t0
    _cur, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    s = res.summary
    return {
        'fidelity': fidelity,
        'sim_s': s['run_length_s'],
        'steps': s['steps'],
        'wall_s': wall,
        'ns_per_step': wall / s['steps'] * 1e9,
        'realtime_factor': s['run_length_s'] / wall,
        'heap_peak_mb': peak / 1e6,
        'max_rss_mb': _rss_mb(),
        'series_rows': len(res.series['t']),
        'energy_wh': s['energy_wh'],
    }


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument('--full', action='store_true', help='also run a full 12 h switching mission')
    ap.add_argument('--json', default=None)
    args = ap.parse_args()
    try:
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    except (AttributeError, OSError):
        pass
    rt = load_trial(TRIAL)
    for fid in ('switching', 'averaged'):  # compile / load the cached kernels
        make_plant(rt, fid).advance_io_period(2)
    rows = []
    print(
        f'{"fidelity":10s} {"sim s":>8s} {"steps":>12s} {"wall s":>8s} {"ns/step":>8s} {"x RT":>7s} '
        f'{"heap MB":>8s} {"RSS MB":>7s}'
    )

    def show(r):
        print(
            f'{r["fidelity"]:10s} {r["sim_s"]:8.0f} {r["steps"]:12d} {r["wall_s"]:8.2f} '
            f'{r["ns_per_step"]:8.1f} {r["realtime_factor"]:7.0f} '
            f'{r["heap_peak_mb"]:8.2f} {r["max_rss_mb"]:7.0f}'
        )

    for seconds in (30.0, 120.0, 480.0):
        r = measure(rt, 'switching', seconds)
        rows.append(r)
        show(r)
    for seconds in (3600.0, 4 * 3600.0, 12 * 3600.0):
        r = measure(rt, 'averaged', seconds)
        rows.append(r)
        show(r)
    # the CLI default (1 s decimation): the series, 128 bytes per kept row, is the only growth
    r = measure(rt, 'averaged', 12 * 3600.0, decimation_s=1.0)
    rows.append(r)
    show(r)
    if args.full:
        r = measure(rt, 'switching', 12 * 3600.0)
        rows.append(r)
        show(r)
    sw = [r for r in rows if r['fidelity'] == 'switching']
    ns = [r['ns_per_step'] for r in sw]
    print(
        f'switching: {min(ns):.1f}-{max(ns):.1f} ns/step (target <= {TARGET_SWITCHING_NS:.0f}); '
        f'12 h at the slowest rate: {max(ns) * 43200 / 11e-6 / 1e9 / 60:.1f} min (target < 7.2 min)'
    )
    av = [r for r in rows if r['fidelity'] == 'averaged' and r['sim_s'] > 40000]
    print(f'averaged: 12 h mission in {av[0]["wall_s"]:.2f} s (target < 30 s)')
    if args.json:
        with open(args.json, 'w') as fh:
            json.dump(rows, fh, indent=2)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
