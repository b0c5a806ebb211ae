"""Issue 18's full sequence on the emulated bench (figures in bench/README.md, "Candidate packs").

    python bench/bench_candidate.py [out dir] [--standard | --characterization RUN_DIR]

1. characterization on an emulated bench whose test cell is the hidden nmc3ah_synthetic (a copy
   of emulated.yaml with `test_cell:`, as test/test_candidate_fit.py), lockstep:
   - default (quick, about 3 min): `hail protocol` from the emulator's SOC 0.85 down to about 0.13
     at 1C in six steps, each with a 10 s 1C pulse and rests, then a charge at the bench's 1.4 A
     (no CV hold);
   - `--standard`: `hail characterize` (CC-CV to full, the pseudo-OCV at C/3 down and up with a CV
     hold, four pulses at SOC steps, 300 s rests; about 16 min here);
   - `--characterization RUN_DIR`: a `hail characterize` run already made (step 1 skipped);
2. `hail fit` its bag (quick: --soc0 0.85, --capacity-ah 3.0, the run has no full charge; standard:
   SOC from the end of the CV hold, the capacity from the C/3 discharge);
3. the fitted cell against the hidden one on a held-out mission profile: the LWV survey mission's
   first hour, the sim's pack current (averaged plant, pure) per cell, scaled by the cells'
   capacity ratio (the same C-rate) and, as a harder case, scaled to take the hidden cell from
   SOC 0.85 to 0.15 in that hour (the characterized range);
4. `hail trial` (lockstep) of uuv_lwv_3kt_hail_demo with the fitted cell (`cell:`, `test_cell:`)
   on the hidden cell's bench, and the baseline: the same trial, the vehicle's CGR18650A pack, on
   the emulated bench (whose test cell is the CGR18650A);
5. `hail compare` baseline, candidate.

Each command runs as a user would; wall times and figures are printed and written to
<out>/figures.json.
"""

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from hail_msgs_py.configio import read_yaml, resolve_config

HIDDEN = 'nmc3ah_synthetic'
STANDARD = ('--rate', 'C/3', '--pulses', 4, '--rest-s', 300)
PROTOCOL = ('[Discharge at 1C for 10 s; Rest for 60 s; Discharge at 1C for 420 s; Rest for 180 s] * 6; '
            'Charge at 1.4 A for 600 s; Rest for 240 s')
EMULATOR_SOC0 = 0.85
TRIAL = 'uuv_lwv_3kt_hail_demo'
HELD_OUT_TRIAL = 'uuv_lwv_survey_demo'
HELD_OUT_S = 3600.0


def hail(*args, timeout=900) -> float:
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, '-m', 'hail_supervisor.cli', *map(str, args)], capture_output=True,
                       text=True, timeout=timeout)
    wall = time.monotonic() - t0
    print(f"$ hail {' '.join(map(str, args))}\n  rc {p.returncode}, {wall:.1f} s")
    if p.returncode != 0:
        print(p.stdout[-4000:] + p.stderr[-4000:])
        raise SystemExit(f'hail {args[0]} failed')
    return wall


def held_out_currents() -> tuple[np.ndarray, float, dict]:
    """The survey mission's per-cell current (discharge +) from the pure averaged sim, its period,
    and what it is."""
    from hail_supervisor.report import pure_simulation
    from hail_supervisor.resolve import resolve_run
    m = resolve_run(HELD_OUT_TRIAL, bench='none', fidelity='averaged', duration_s=HELD_OUT_S)
    sim = pure_simulation(m, HELD_OUT_S)
    i_cell = sim['i'] / m.sim_pack.parallel
    return i_cell, sim['period_s'], {'trial': HELD_OUT_TRIAL, 'seconds': HELD_OUT_S,
                                     'pack': f'{m.sim_pack.series}s{m.sim_pack.parallel}p {m.sim_pack.cell}',
                                     'sim_cell': m.sim_pack.cell}


def main(out: Path, standard: bool = False, characterization: Path | None = None) -> dict:
    from hail_sim.battery import load_cell_parameters
    from hail_supervisor.fit import held_out_error
    out.mkdir(parents=True, exist_ok=True)
    standard = standard or characterization is not None
    fig = {'protocol': ('hail characterize ' + ' '.join(map(str, STANDARD))) if standard else PROTOCOL,
           'hidden_cell': HIDDEN}

    d = read_yaml(resolve_config('emulated', 'benches'))
    d.update(name='emulated_nmc3ah', test_cell=HIDDEN)
    bench = out / 'emulated_nmc3ah.yaml'
    bench.write_text(yaml.safe_dump(d))

    char = characterization or out / 'characterization'
    if characterization is not None:
        fig['characterization'] = str(characterization)
    elif standard:
        fig['protocol_wall_s'] = hail('characterize', bench, *STANDARD, '--out', char, '--no-progress',
                                      timeout=3 * 3600)
    else:
        fig['protocol_wall_s'] = hail('protocol', bench, PROTOCOL, '--out', char, '--no-progress')
    fitted = out / 'nmc3ah_fit.yaml'
    # the standard run starts full (its CV hold) and measures its capacity (its C/3 discharge)
    soc = () if standard else ('--soc0', EMULATOR_SOC0, '--capacity-ah', 3.0)
    fig['fit_wall_s'] = hail('fit', char, *soc, '--name', 'nmc3ah_fit', '--out', fitted)
    header = fitted.read_text().split('kind: cell')[0]
    print(header)
    fig['fit_residual_all_rms_mV'] = float(header.split('#   all')[1].split()[1])
    fig['fit_residual_all_max_mV'] = float(header.split('#   all')[1].split()[2])

    hidden, cell = load_cell_parameters(HIDDEN), load_cell_parameters(fitted)
    i_cell, dt, what = held_out_currents()
    sim_cell = load_cell_parameters(what['sim_cell'])
    fig['held_out'] = what
    for label, scale in (('same C-rate', hidden.capacity_c / sim_cell.capacity_c),
                         ('to SOC 0.15', 0.70 * hidden.capacity_c / float(np.sum(i_cell) * dt))):
        i = i_cell * scale
        v_true, v_fit = held_out_error(hidden, cell, i, dt, EMULATOR_SOC0)
        err = (v_fit - v_true) * 1e3
        soc_drop = float(np.sum(i) * dt / hidden.capacity_c)
        r = {'scale': float(scale), 'i_mean_A': float(np.mean(i)), 'i_max_A': float(np.max(i)),
             'i_min_A': float(np.min(i)), 'soc_drop': soc_drop,
             'rms_mV': float(np.sqrt(np.mean(err ** 2))), 'max_mV': float(np.abs(err).max())}
        fig['held_out'][label] = r
        print(f"held out ({HELD_OUT_TRIAL}, first {HELD_OUT_S:.0f} s, {label}: x{scale:.3f}, mean "
              f"{r['i_mean_A']:.3f} A, {r['i_min_A']:.3f}..{r['i_max_A']:.3f} A, SOC 0.85 -> "
              f"{0.85 - soc_drop:.3f}): RMS {r['rms_mV']:.3f} mV, max {r['max_mV']:.3f} mV")

    t = read_yaml(resolve_config(TRIAL, 'trials'))
    t.pop('output', None)
    # the fitted cell's SOC scale is its own: its sim pack starts where the test pack's
    # open-circuit voltage puts it, as a lab puts a model at a rested cell
    t.update(name=f'{TRIAL}_nmc3ah_fit', cell=str(fitted), test_cell=HIDDEN, initial_soc_from='test_pack_ocv')
    cand_trial = out / 'candidate_trial.yaml'
    cand_trial.write_text(yaml.safe_dump(t))
    base_run, cand_run = out / 'baseline', out / 'candidate'
    fig['baseline_trial_wall_s'] = hail('trial', TRIAL, '--bench', 'emulated', '--timing', 'lockstep',
                                        '--out', base_run, '--no-progress')
    fig['candidate_trial_wall_s'] = hail('trial', cand_trial, '--bench', bench, '--timing', 'lockstep',
                                         '--out', cand_run, '--no-progress')
    for name, run in (('baseline', base_run), ('candidate', cand_run)):
        rj = json.loads((run / 'run.json').read_text())
        e = json.loads((run / 'report' / 'report.json').read_text())['energy']
        sim = json.loads((run / 'results' / 'sim.json').read_text())
        fig[f'{name}_trial'] = {'outcome': rj['outcome'], 'reason': rj.get('reason'),
                                'E_HAIL_Wh': e['E_HAIL_Wh'], 'E_Sim_Wh': e['E_Sim_Wh'],
                                'err_HAIL_vs_Sim_pct': e['err_HAIL_vs_Sim_pct'],
                                'initial_soc': sim.get('initial_soc')}
        print(f"{name} trial: {rj['outcome']} ({rj.get('reason')}); HAIL {e['E_HAIL_Wh']:.4f} Wh, "
              f"Sim {e['E_Sim_Wh']:.4f} Wh, HAIL vs Sim {e['err_HAIL_vs_Sim_pct']:.4f} %; "
              f"initial SOC {sim.get('initial_soc')}")

    cmp_dir = out / 'compare'
    fig['compare_wall_s'] = hail('compare', base_run, cand_run, '--out', cmp_dir)
    for f in sorted(cmp_dir.iterdir()):
        print(f'  {f}')
    md = sorted(cmp_dir.glob('*.md'))
    if md:
        print(md[0].read_text())
    (out / 'figures.json').write_text(json.dumps(fig, indent=1))
    print(f'figures: {out / "figures.json"}')
    return fig


if __name__ == '__main__':
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('out', nargs='?', type=Path, help='output folder (default a fresh temporary one)')
    how = ap.add_mutually_exclusive_group()
    how.add_argument('--standard', action='store_true', help='characterize with `hail characterize`')
    how.add_argument('--characterization', type=Path, metavar='RUN_DIR',
                     help='fit this `hail characterize` run instead of running one')
    a = ap.parse_args()
    main(a.out or Path(tempfile.mkdtemp(prefix='hail-candidate-')), a.standard, a.characterization)
