"""HEV plant speed and cycle figures: a full UDDS (1369 s) at both fidelities, plus the other cycles.

    .venv/bin/python bench/bench_hev_plant.py            # UDDS switching + averaged, other cycles averaged
    .venv/bin/python bench/bench_hev_plant.py --all-switching   # every cycle at the switching level too
    .venv/bin/python bench/bench_hev_plant.py --json out.json

Each run goes through the same path as ``hail-sim run`` (:func:`hail_sim.sim.run`: the plant in 1 s
chunks, 1 s decimated series), one thread, after a warm-up call (numba compile excluded).
Targets (issue 4): switching UDDS under 60 s, averaged under 5 s, on one core of the dev machine.
"""

from __future__ import annotations

import argparse
import json
import time

from hail_sim import sim
from hail_sim.config import load_trial
from hail_sim.vehicles import make_plant

TARGET_S = {'switching': 60.0, 'averaged': 5.0}


def measure(trial: str, fidelity: str) -> dict:
    rt = load_trial(trial)
    t0 = time.perf_counter()
    res = sim.run(rt, fidelity, progress=False)
    wall = time.perf_counter() - t0
    s = res.summary
    return {
        'trial': trial,
        'fidelity': fidelity,
        'step_us': s['step_s'] * 1e6,
        'sim_s': s['run_length_s'],
        'steps': s['steps'],
        'wall_s': wall,
        'ns_per_step': wall / s['steps'] * 1e9,
        'realtime_factor': s['run_length_s'] / wall,
        'charge_c': s['net_charge_c'],
        'charge_per_string_c': s['charge_per_string_c'],
        'wh_per_km': s['energy_wh_per_km'],
        'trace_miss_kmh': s['trace_miss_kmh_rms'],
        'distance_km': s['distance_km'],
        'end_soc': s['end_soc'],
        'regen_wh': s['regen_wh'],
    }


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument('--all-switching', action='store_true')
    ap.add_argument('--json', default=None)
    args = ap.parse_args()
    for f in ('switching', 'averaged'):  # warm-up: compile outside the timed runs
        make_plant(load_trial('hev_udds'), f).advance_io_period(2)
    runs = [measure('hev_udds', 'switching'), measure('hev_udds', 'averaged')]
    for trial in ('hev_hwfet', 'hev_us06', 'hev_ftp75'):
        runs.append(measure(trial, 'averaged'))
        if args.all_switching:
            runs.append(measure(trial, 'switching'))
    hdr = 'trial fidelity step_us steps wall_s ns/step xRT charge_C C/string Wh/km miss_kmh km end_soc'
    print(hdr)
    for r in runs:
        print(
            f'{r["trial"]} {r["fidelity"]} {r["step_us"]:g} {r["steps"]:.3g} {r["wall_s"]:.2f} '
            f'{r["ns_per_step"]:.1f} {r["realtime_factor"]:.0f} {r["charge_c"]:.0f} '
            f'{r["charge_per_string_c"]:.1f} {r["wh_per_km"]:.1f} {r["trace_miss_kmh"]:.3f} '
            f'{r["distance_km"]:.3f} {r["end_soc"]:.4f}'
        )
    sw, av = runs[0], runs[1]
    dq = (sw['charge_c'] - av['charge_c']) / av['charge_c'] * 100
    print(f'UDDS charge switching vs averaged: {dq:+.2f} % (limit 1 %)')
    for r in (sw, av):
        ok = r['wall_s'] < TARGET_S[r['fidelity']]
        verdict = 'met' if ok else 'MISSED'
        print(f'UDDS {r["fidelity"]}: {r["wall_s"]:.2f} s, target < {TARGET_S[r["fidelity"]]:g} s: {verdict}')
    if args.json:
        with open(args.json, 'w') as fh:
            json.dump(runs, fh, indent=2)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
