"""`hail fit <run>`: the 2-RC cell model (hail_sim.battery) fitted to a protocol run's test pack.

The data: the bag's test pack readings (test_pack_state: the bridge's raw voltage, current and
temperature each period, pack level; per cell: V / series, I / parallel). The model: the sim's own
cell kernel (battery.cell_voltage / cell_advance, the exact ZOH update the plants and the bench
emulator step), run over the recorded current, so the written YAML is a set the sim steps the same
way. The fit: scipy.optimize.least_squares on the voltage residual of every period (a time-domain
fit: the pulse edges give R_s, their relaxations the two RC branches, the slow sweeps and the rests
the open-circuit voltage), all parameters at once.

The form is the cell configs' only one, ``a exp(b s) + c + d s + e s^2 + f s^3`` per function:
- voc: a, c, d, e, f with b fixed (FIT_KNEE_B; a and b together are not identifiable from a record
  that stays above the knee); a only when the record reaches below SOC FIT_KNEE_SOC, else 0;
- r_s, r_ts, c_ts, r_tl, c_tl: c + d s (e = f = 0), each through its values at the ends of the
  record's SOC range (bounded positive there); the three resistances also get a knee, a >= 0 with
  the same fixed b, when the record reaches below FIT_KNEE_SOC: a cell's resistance rises steeply
  near empty, and a straight line through a record that reaches there is tilted by it, which put
  11.8 mV RMS on the mid-SOC pulses of `hail characterize`'s run. The capacitances stay straight
  (a knee amplitude of either sign could take one negative inside the range).

SOC: 1 at the end of the run's last CV hold at the cell's rated maximum (a full cell), counted from
there by the recorded current over the capacity; or, given ``--soc0``, that SOC at the run's start
(the emulated bench starts its pack at the manifest's emulator.soc, 0.85: a short run needs no full
charge). The capacity cannot come from the voltage fit
(any capacity rescales SOC affinely, which the OCV and R, C functions absorb exactly): it is the
charge of the run's first discharge from a full cell (the end of a CV hold, not necessarily the
last: `hail characterize` discharges after its first) to the rated minimum (the
characterization's pseudo-OCV step, the capacity at that rate) or, for a run without one, the
``--capacity-ah`` given (the datasheet's nominal).

Confidence: one standard deviation of each fitted quantity from the Jacobian at the solution,
(J^T J)^-1 s^2 with s^2 the residual variance; the residuals of successive periods are correlated
(the model's own error is slow), so these are lower bounds on the true uncertainty.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba import njit

from hail_sim.battery import (FUNC_NAMES, SOC_RC_FLOOR, X_SIZE, X_SOC, X_TEMP, CellParameters,
                              cell_advance, cell_voltage)

FIT_KNEE_B = -20.0     # the knees' exponent (fixed: see the module docstring)
FIT_KNEE_SOC = 0.2     # the knees' amplitudes are fitted when the record reaches below this SOC
R_KNEE_NAMES = ('r_s', 'r_ts', 'r_tl')
PULSE_MAX_S = 60.0     # a discharge or charge step this short is a pulse (its own residual row)


@njit(cache=True, nogil=True)
def simulate_cell(p, x0, i_cell, dt, ambient_c):
    """Terminal voltage of a cell of parameters ``p`` from state ``x0`` carrying ``i_cell[k]``
    over ``dt[k]``, read at the start of each period (as the emulator's bench reads it)."""
    x = x0.copy()
    v = np.empty(len(i_cell))
    for k in range(len(i_cell)):
        v[k] = cell_voltage(p, x, i_cell[k])
        cell_advance(p, x, i_cell[k], dt[k], ambient_c)
    return v


@dataclass
class FitData:
    t: np.ndarray          # s from the first reading
    v: np.ndarray          # cell voltage [V]
    i: np.ndarray          # cell current [A], discharge +
    dt: np.ndarray         # how long each current was held [s]
    soc: np.ndarray        # SOC at each reading (counted from the anchor)
    temperature_c: float
    capacity_c: float
    steps: list            # the protocol node's per-step results
    kind: np.ndarray       # step type of each reading (residual rows)
    capacity_source: str
    anchor: str


def _step_kind(text: str) -> str:
    word = text.split()[0].lower()
    if word in ('discharge', 'charge'):
        dur = text.lower().split(' for ')
        if len(dur) > 1:
            q, unit = dur[1].split()[:2]
            secs = float(q) * {'s': 1, 'second': 1, 'seconds': 1, 'minute': 60, 'minutes': 60,
                               'hour': 3600, 'hours': 3600}.get(unit.rstrip(','), math.inf)
            if secs <= PULSE_MAX_S:
                return f'{word} pulse'
    return word


def capacity_steps(done: list[dict], holds: list[dict], v_min: float) -> tuple[dict, dict] | None:
    """The steps the capacity is measured over: the first discharge that ended at the rated
    minimum after a full cell, and the hold that made the cell full just before it (``done``,
    ``holds``: the run's step records). `hail characterize` discharges after its first hold and
    anchors SOC at its last."""
    pairs = [(h, st) for h in holds for st in done
             if st['start_s'] >= h['end_s'] - 1e-6 and st['text'].lower().startswith('discharge')
             and st['ended'].endswith(f'{v_min:g} V')]
    return min(pairs, key=lambda hs: (hs[1]['start_s'], -hs[0]['end_s'])) if pairs else None


def load_fit_data(run_dir: str | Path, capacity_ah: float | None = None,
                  soc0: float | None = None) -> FitData:
    """The test pack's record of protocol run ``run_dir`` per cell, its SOC anchored and counted."""
    from .report import load_bag_series, run_manifest, run_namespace
    run_dir = Path(run_dir)
    m = run_manifest(run_dir)
    if m.protocol is None:
        raise ValueError(f'{run_dir}: not a protocol run (hail protocol / hail characterize)')
    res = json.loads((run_dir / 'results' / 'sim.json').read_text())
    steps = res.get('protocol', [])
    s = load_bag_series(run_dir / 'bag', run_namespace(run_dir, m), m.run_id)
    tp = s['test_pack']
    if len(tp) < 10:
        raise ValueError(f'{run_dir}: the bag holds {len(tp)} test pack readings')
    n, par = m.test_pack.series, m.test_pack.parallel
    t = (tp[:, 0] - tp[0, 0]) * 1e-9
    v, i = tp[:, 1] / n, tp[:, 2] / par
    period = m.timing.io_period_s
    dt = np.diff(t, append=t[-1] + period)
    q = np.concatenate([[0.0], np.cumsum(i * dt)[:-1]])  # charge out before each reading [C]
    v_max = m.protocol.pack['v_max']
    v_min = m.protocol.pack['v_min']
    done = [st for st in steps if st['end_s'] == st['end_s']]  # NaN: never ended
    holds = [st for st in done if st['text'].lower().startswith('hold at')
             and abs(float(st['text'].split()[2]) - v_max) < 1e-6]
    if soc0 is not None:
        t_full, k_full = 0.0, 0
        anchor = f'SOC {soc0:g} at the start (given: --soc0)'
    elif not holds:
        raise ValueError(f'{run_dir}: no completed "Hold at {v_max:g} V" step: the run never marks a '
                         f'full cell to count SOC from')
    else:
        t_full = holds[-1]['end_s']
        k_full = int(np.searchsorted(t, t_full - 1e-6))
        anchor = f"SOC 1 at the end of step {holds[-1]['step']} '{holds[-1]['text']}' ({t_full:.0f} s)"
    full_discharge = capacity_steps(done, holds if soc0 is None else [], v_min)
    if capacity_ah is not None:
        capacity_c, cap_src = capacity_ah * 3600.0, f'given: {capacity_ah:g} Ah (--capacity-ah)'
    elif full_discharge:
        h, st = full_discharge
        k_from = int(np.searchsorted(t, h['end_s'] - 1e-6))
        k_end = int(np.searchsorted(t, st['end_s'] - 1e-6))
        capacity_c = float(q[k_end] - q[k_from])
        cap_src = (f"measured: the charge from full (the end of step {h['step']}) to {v_min:g} V by "
                   f"step {st['step']} '{st['text']}'")
    else:
        raise ValueError(f'{run_dir}: no discharge from full to {v_min:g} V in the run: give the '
                         f'capacity (--capacity-ah, the datasheet\'s nominal)')
    soc = (1.0 if soc0 is None else soc0) - (q - q[k_full]) / capacity_c
    kind = np.array(['rest'] * len(t), dtype=object)
    for st in steps:
        end = st['end_s'] if st['end_s'] == st['end_s'] else math.inf
        kind[(t >= st['start_s'] - 1e-6) & (t < end - 1e-6)] = _step_kind(st['text'])
    return FitData(t, v, i, dt, soc, float(np.median(tp[:, 3])), capacity_c, steps, kind, cap_src, anchor)


# -- the parameter vector ---------------------------------------------------------------------------
RC_NAMES = FUNC_NAMES[1:]


@dataclass
class Layout:
    """The parameter vector: [voc.a], voc.c..f, each R and C at s_lo and s_hi, [each R's knee]."""
    s_lo: float
    s_hi: float
    knee: bool

    @property
    def names(self) -> list[str]:
        voc = (['voc.a'] if self.knee else []) + ['voc.c', 'voc.d', 'voc.e', 'voc.f']
        knees = [f'{k}.a' for k in R_KNEE_NAMES] if self.knee else []
        return voc + [f'{k}@{s}' for k in RC_NAMES for s in ('lo', 'hi')] + knees

    def functions(self, x: np.ndarray) -> dict[str, list[float]]:
        j = 1 if self.knee else 0
        a = x[0] if self.knee else 0.0
        b = FIT_KNEE_B if self.knee else 0.0
        f = {'voc': [float(a), b, *map(float, x[j:j + 4])]}
        n_lin = j + 4 + 2 * len(RC_NAMES)
        knees = dict(zip(R_KNEE_NAMES, x[n_lin:], strict=True)) if self.knee else {}
        for n_, k in enumerate(RC_NAMES):
            # lo, hi: the straight part's values at the range's ends; a knee only adds to it
            lo, hi = x[j + 4 + 2 * n_], x[j + 5 + 2 * n_]
            d = (hi - lo) / (self.s_hi - self.s_lo)
            ka = float(knees.get(k, 0.0))
            f[k] = [ka, b if ka else 0.0, float(lo - d * self.s_lo), float(d), 0.0, 0.0]
        return f


def _params(layout: Layout, x, template: np.ndarray) -> np.ndarray:
    p = template.copy()
    for k, name in enumerate(FUNC_NAMES):
        p[6 * k:6 * k + 6] = layout.functions(x)[name]
    return p


def _start(data: FitData, layout: Layout) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Start, lower and upper bounds: the OCV a cubic through the readings at low current, R and
    C of an 18650-sized cell."""
    quiet = np.abs(data.i) < 0.05 * data.capacity_c / 3600.0
    sel = quiet if quiet.sum() > 20 else np.ones_like(quiet)
    cubic = np.linalg.lstsq(np.vander(data.soc[sel], 4, increasing=True), data.v[sel], rcond=None)[0]
    voc = ([-0.1] if layout.knee else []) + list(cubic)
    rc = {'r_s': 0.03, 'r_ts': 0.02, 'c_ts': 1000.0, 'r_tl': 0.02, 'c_tl': 20000.0}
    n_knees = len(R_KNEE_NAMES) if layout.knee else 0
    x0 = np.array(voc + [rc[k] for k in RC_NAMES for _ in (0, 1)] + [0.01] * n_knees)
    lo = np.array([-5.0] * (1 if layout.knee else 0) + [-np.inf] * 4
                  + [1e-4 if k.startswith('r') else 10.0 for k in RC_NAMES for _ in (0, 1)]
                  + [0.0] * n_knees)
    hi = np.array([0.0] * (1 if layout.knee else 0) + [np.inf] * 4
                  + [1.0 if k.startswith('r') else 1e6 for k in RC_NAMES for _ in (0, 1)]
                  + [1.0] * n_knees)
    return x0, lo, hi


@dataclass
class FitResult:
    cell: CellParameters
    data: FitData
    layout: Layout
    x: np.ndarray
    sigma: np.ndarray
    v_fit: np.ndarray
    residual_v: np.ndarray
    cost_evals: int

    def residual_table(self) -> list[tuple[str, int, float, float]]:
        """(step type, readings, RMS mV, max |mV|), all readings first."""
        r = self.residual_v * 1e3
        rows = [('all', len(r), float(np.sqrt(np.mean(r ** 2))), float(np.abs(r).max()))]
        for k in sorted(set(self.data.kind)):
            sel = self.data.kind == k
            rms = float(np.sqrt(np.mean(r[sel] ** 2)))
            rows.append((k, int(sel.sum()), rms, float(np.abs(r[sel]).max())))
        return rows


def fit_cell(data: FitData, name: str, template: CellParameters) -> FitResult:
    """The 2-RC parameters of ``data`` (least squares on every reading's voltage); thermal
    constants and ratings from ``template`` (the bench's test cell file: what the lab knew)."""
    from scipy.optimize import least_squares
    s_lo, s_hi = float(max(data.soc.min(), SOC_RC_FLOOR)), float(min(data.soc.max(), 1.0))
    layout = Layout(s_lo, s_hi, knee=bool(data.soc.min() < FIT_KNEE_SOC))
    p_template = template.to_array()
    p_template[36] = data.capacity_c
    x_init = np.zeros(X_SIZE)
    x_init[X_SOC] = data.soc[0]
    x_init[X_TEMP] = data.temperature_c

    def resid(x):
        v = simulate_cell(_params(layout, x, p_template), x_init, data.i, data.dt, data.temperature_c)
        return v - data.v

    x0, lo, hi = _start(data, layout)
    sol = least_squares(resid, x0, bounds=(lo, hi), x_scale='jac', method='trf', xtol=1e-10, ftol=1e-12)
    r = sol.fun
    dof = max(len(r) - len(sol.x), 1)
    s2 = float(r @ r) / dof
    jtj = sol.jac.T @ sol.jac
    sigma = np.sqrt(np.clip(np.diag(np.linalg.pinv(jtj)) * s2, 0.0, None))
    funcs = layout.functions(sol.x)
    cell = template.model_copy(update={'name': name, 'capacity_c': data.capacity_c, 'functions': funcs})
    cell = CellParameters.model_validate(cell.model_dump())  # positivity over [SOC_RC_FLOOR, 1]
    return FitResult(cell, data, layout, sol.x, sigma, r + data.v, r, int(sol.nfev))


def held_out_error(true_cell: CellParameters, fitted: CellParameters, i_cell: np.ndarray, dt: float,
                   soc0_true: float, ambient_c: float = 25.0) -> tuple[np.ndarray, np.ndarray]:
    """Both cells' terminal voltage on current profile ``i_cell`` (each value held ``dt``), both
    from rest at the same open-circuit voltage: the true cell at ``soc0_true``, the fitted one at
    the SOC where its own OCV reads the same (how a lab puts a model at a rested cell)."""
    from scipy.optimize import brentq
    v0 = true_cell.ocv(soc0_true)
    inside = fitted.ocv(0.0) < v0 < fitted.ocv(1.0)
    soc0_fit = brentq(lambda s: fitted.ocv(s) - v0, 0.0, 1.0) if inside else soc0_true
    out = []
    for cell, soc0 in ((true_cell, soc0_true), (fitted, soc0_fit)):
        x = np.zeros(X_SIZE)
        x[X_SOC], x[X_TEMP] = soc0, ambient_c
        out.append(simulate_cell(cell.to_array(), x, np.asarray(i_cell, float),
                                 np.full(len(i_cell), float(dt)), ambient_c))
    return out[0], out[1]


# -- writing it -----------------------------------------------------------------------------------
def cell_yaml(res: FitResult, run_dir: Path) -> str:
    d = res.data
    lines = [f'# {res.cell.name}: the 2-RC cell model fitted by `hail fit` (hail_supervisor/fit.py) to',
             f'# protocol run {run_dir.resolve()}',
             f'# ({len(d.t)} test pack readings, {d.t[-1]:.0f} s, SOC {d.soc.min():.3f}-{d.soc.max():.3f},',
             f'# {d.temperature_c:.1f} C; the form of config/packs: a exp(b s) + c + d s + e s^2 + f s^3).',
             f'# SOC: {d.anchor}; capacity {d.capacity_c / 3600:.4f} Ah, {d.capacity_source}.',
             '# Outside the record\'s SOC range every function is extrapolated: trust it inside.',
             '#', '# Residuals (model - measured, per cell):',
             '#   step type         readings   RMS mV   max mV']
    lines += [f'#   {k:<17} {n:>8} {rms:>8.3f} {mx:>8.3f}' for k, n, rms, mx in res.residual_table()]
    lines += ['#', '# Confidence: 1 sigma from the Jacobian at the solution (a lower bound: successive',
              '# readings\' residuals are correlated). R, C at the record\'s SOC ends '
              f'(lo {res.layout.s_lo:.3f}, hi {res.layout.s_hi:.3f}):']
    for name, val, sig in zip(res.layout.names, res.x, res.sigma, strict=True):
        rel = f'{100 * sig / abs(val):.2g} %' if val != 0 else ''
        lines.append(f'#   {name:<8} {val:>14.6g} +- {sig:<11.3g} {rel}')
    lines.append("# Thermal constants and ratings: the bench's test cell file's (the datasheet's part),")
    lines.append('# not fitted.')
    import yaml
    body = yaml.safe_dump(res.cell.model_dump(mode='json', exclude_none=True), sort_keys=False,
                          default_flow_style=None, width=120)
    return '\n'.join(lines) + '\n' + body


def plot_fit(res: FitResult, path: Path, true_cell: CellParameters | None = None) -> Path:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    d = res.data
    fig, ax = plt.subplots(3, 1, figsize=(10, 10), height_ratios=[3, 1, 3])
    ax[0].plot(d.t / 60, d.v, 'k-', lw=1.5, label='measured (test pack / series)')
    ax[0].plot(d.t / 60, res.v_fit, 'r--', lw=1, label='fitted model')
    ax[0].set_ylabel('cell voltage [V]')
    ax[0].legend()
    ax[0].grid(alpha=0.3)
    ax[1].plot(d.t / 60, res.residual_v * 1e3, 'b-', lw=0.7)
    ax[1].set_ylabel('model - measured [mV]')
    ax[1].set_xlabel('time [min]')
    ax[1].grid(alpha=0.3)
    s = np.linspace(0.0, 1.0, 201)
    ax[2].plot(s, [res.cell.ocv(x) for x in s], 'r-', label=f'{res.cell.name} OCV (fitted)')
    if true_cell is not None:
        ax[2].plot(s, [true_cell.ocv(x) for x in s], 'k:', label=f'{true_cell.name} OCV (true)')
    ax[2].axvspan(d.soc.min(), d.soc.max(), color='0.9', label='SOC range of the record')
    ax[2].set_xlabel('SOC')
    ax[2].set_ylabel('OCV [V]')
    ax[2].legend()
    ax[2].grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def main_fit(args) -> int:
    """`hail fit RUN [--name N] [--out F] [--capacity-ah Q]`."""
    import sys

    from hail_sim.battery import load_cell_parameters

    from .report import run_manifest
    run_dir = Path(args.run)
    try:
        m = run_manifest(run_dir)
        data = load_fit_data(run_dir, args.capacity_ah, args.soc0)
        template = load_cell_parameters(m.test_pack.cell)
    except (ValueError, FileNotFoundError) as e:
        print(f'hail fit: {e}', file=sys.stderr)
        return 2
    name = args.name or f'{m.test_pack.cell}_fit'
    res = fit_cell(data, name, template)
    out = Path(args.out) if args.out else run_dir / 'fit' / f'{name}.yaml'
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(cell_yaml(res, run_dir))
    png = plot_fit(res, out.with_suffix('.png'))
    for k, n, rms, mx in res.residual_table():
        print(f'{k:<17} {n:>8} readings  RMS {rms:7.3f} mV  max {mx:7.3f} mV')
    print(f'cell {name}: {out} (plot {png})')
    return 0


def add_arguments(sub) -> None:
    p = sub.add_parser('fit', help="fit the 2-RC cell model to a protocol run's test pack; write a cell YAML")
    p.add_argument('run', help='the run directory of `hail characterize` or `hail protocol`')
    p.add_argument('--name', help="the fitted cell's name (default <test cell>_fit)")
    p.add_argument('--out', help='the YAML to write (default <run>/fit/<name>.yaml; a .png beside it)')
    p.add_argument('--capacity-ah', type=float, default=None,
                   help='the cell capacity, when the run has no discharge from full to the cut-off')
    p.add_argument('--soc0', type=float, default=None,
                   help="the SOC at the run's start, when it has no CV hold to mark a full cell")
