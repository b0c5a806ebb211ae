"""Whole-trial benchmarks on the emulated bench (issue 6 figures).

    python bench/bench_trial.py lockstep-12h   # LWV 3 kn 12 h HAIL trial, lockstep, 0.5 s I/O
    python bench/bench_trial.py realtime [s]   # 1 kHz realtime HAIL for s seconds (default 600)
    python bench/bench_trial.py seed-errors    # 1 h LWV 3 kn lockstep with the seed's imperfections

Each runs `hail trial` as a user would and prints the figures from its run.json and report.
"""

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def hail_trial(*args) -> tuple[dict, dict, float]:
    out = Path(tempfile.mkdtemp(prefix='hail-bench-')) / 'run'
    t0 = time.monotonic()
    subprocess.run([sys.executable, '-m', 'hail_supervisor.cli', 'trial', *args, '--out', str(out),
                    '--no-progress'], check=False)
    wall = time.monotonic() - t0
    run = json.loads((out / 'run.json').read_text())
    report = json.loads((out / 'report' / 'report.json').read_text()) if (out / 'report').exists() else {}
    print(f'run directory: {out}')
    return run, report, wall


def show(run, report, wall):
    sim = run.get('sim', {})
    e = report.get('energy', {})
    n, loop_s = sim.get('periods', 0), sim.get('wall_s', float('nan'))
    print(f"outcome {run['outcome']} ({run['reason']}); whole command {wall:.1f} s, sim loop "
          f"{loop_s:.1f} s for {sim.get('sim_time_s', 0):.0f} s sim time, {n} exchanges "
          f"({n / loop_s:.0f}/s)")
    if e:
        print(f"energy: HAIL {e['E_HAIL_Wh']:.4f} Wh, logger {e['E_logger_Wh']:.4f} Wh, "
              f"Sim {e['E_Sim_Wh']:.4f} Wh; HAIL vs Sim {e['err_HAIL_vs_Sim_pct']:.4f} %, "
              f"logger vs Sim {e['err_logger_vs_Sim_pct']:.3f} %, "
              f"HAIL vs logger {e['err_HAIL_vs_logger_pct']:.3f} %")
    if 'timing_stats' in sim:
        ts = sim['timing_stats']
        print(f"lateness p50 {ts['p50_us']:.1f} us, p99 {ts['p99_us']:.1f} us, max {ts['max_us']:.1f} us, "
              f"overruns {ts['overruns']}, missed exchanges {sim.get('missed_exchanges')}, "
              f"scheduling {sim.get('scheduling', {}).get('scheduler')}")


def main():
    what = sys.argv[1] if len(sys.argv) > 1 else 'lockstep-12h'
    if what == 'lockstep-12h':
        show(*hail_trial('uuv_lwv_3kt_12h_hail', '--bench', 'emulated', '--timing', 'lockstep'))
    elif what == 'realtime':
        secs = sys.argv[2] if len(sys.argv) > 2 else '600'
        show(*hail_trial('uuv_lwv_3kt_12h', '--bench', 'emulated', '--timing', 'realtime',
                         '--duration', secs))
    elif what == 'seed-errors':
        show(*hail_trial('uuv_lwv_3kt_12h_hail', '--bench', 'emulated', '--timing', 'lockstep',
                         '--imperfections', 'seed', '--duration', '3600'))
    else:
        raise SystemExit(f'unknown benchmark {what!r}')


if __name__ == '__main__':
    main()
