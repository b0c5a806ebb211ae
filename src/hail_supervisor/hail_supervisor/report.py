"""The trial report, from a run directory's bag (no ROS graph needed).

    hail report out/<run>            # writes out/<run>/report/

Compares, as the seed's tables 4.4-4.7, the energy of the trial three ways:
- HAIL: the platform's own figure, demanded current x returned (scaled) pack voltage per I/O
  period, paired by stamp;
- logger: the independent 2 s logger (the seed's external DAQ) on the test pack, V x I scaled to
  the simulated pack, each sample held over its own interval (midpoints, clipped to the run);
- Sim: a pure simulation of the same trial and duration on the plant's own pack model, run now
  from the run manifest recorded in the bag (the test pack, the I/O period and the resolved
  configuration all come from it: nothing is re-read from the trial's files).
And, as table 3.3, the charge withdrawn from one string (the test pack's scale). Plus plots of
voltage, current and power (HAIL vs logger vs Sim, full run and a startup close-up, as figures
4.5-4.15), the timing summary and the supervisor's events, as Markdown, CSV and PNG.

The run's topics are read under its namespace (the recorder's, `hail.namespace` in the bag, else
the manifest's `ros.namespace`): `/rig2/sim/pack_state` for a trial run with `--namespace /rig2`.
The global /diagnostics of a domain shared with another rig holds both rigs' statuses: the report
keeps those naming its namespace (contract.NAMESPACE_KEY).
"""

from __future__ import annotations

import csv
import json
import math
import time
from pathlib import Path

import numpy as np

from hail_msgs_py import contract, convert
from hail_msgs_py.configio import ConfigError
from hail_msgs_py.manifest import MANIFEST_FILE, RunManifest, load_manifest, manifest_from_json

from .bag import bag_custom_data, read_bag


def _err(a: float, b: float) -> float:
    return abs(a - b) / abs(b) * 100.0 if b else math.nan


def load_bag_series(bag: Path, namespace: str = contract.DEFAULT_NAMESPACE) -> dict:
    """The bag's loop, telemetry, logger and event streams (those of ``namespace``) as arrays /
    lists."""
    names = {t.full_name(namespace): k for k, t in contract.TOPICS.items()}
    demands, feedback, logger, test_pack, twin, events, diags = {}, {}, [], [], [], [], []
    sim_pack = []
    for topic, _, _, msg in read_bag(bag):
        key = names.get(topic)
        if key is None:
            continue
        rec = convert.from_msg(key, msg)
        if key == 'pack_current_demand':
            demands[rec.stamp_ns] = (rec.current_a, rec.twin_voltage_v)
        elif key == 'pack_feedback':
            feedback.setdefault(rec.stamp_ns, (rec.voltage_v, rec.current_a, rec.temperature_c))
        elif key == 'logger_pack_state':
            logger.append((rec.stamp_ns, rec.voltage_v, rec.current_a))
        elif key == 'test_pack_state':
            test_pack.append((rec.stamp_ns, rec.voltage_v, rec.current_a, rec.temperature_c))
        elif key == 'sim_pack_state':
            sim_pack.append((rec.stamp_ns, rec.voltage_v, rec.current_a, rec.soc))
        elif key == 'twin_pack_state':
            twin.append((rec.stamp_ns, rec.voltage_v, rec.current_a, rec.soc))
        elif key == 'events':
            events += [(rec.stamp_ns, e) for e in rec.entries]
        elif key == 'diagnostics':
            diags += [e for e in rec.entries if e.name.startswith(contract.SIM_NODE)
                      and contract.from_namespace(e, namespace)]
    # every demand, with the bench voltage the sim ran on: its own reply, or in realtime, where
    # a late reply is a missed exchange and the sim holds the last voltage, the newest earlier
    # reply (by stamp; before the first one, the twin's voltage)
    stamps = np.array(sorted(demands), dtype=np.int64)
    fb_stamps = np.array(sorted(feedback), dtype=np.int64)
    held = np.searchsorted(fb_stamps, stamps, side='right') - 1
    fb = np.array([feedback[s][:2] for s in fb_stamps], dtype=float).reshape(-1, 2)
    v_twin = np.array([demands[s][1] for s in stamps])
    v_hail = np.where(held >= 0, fb[np.maximum(held, 0), 0] if len(fb) else np.nan, v_twin)
    return {
        't': stamps * 1e-9,
        'i_demand': np.array([demands[s][0] for s in stamps]),
        'v_twin': v_twin,
        'v_hail': v_hail,
        'i_measured': np.where(held >= 0, fb[np.maximum(held, 0), 1] if len(fb) else np.nan, np.nan),
        'answered': len(set(demands) & set(feedback)),
        'unanswered': len(set(demands) - set(feedback)),
        'logger': np.array(sorted(logger), dtype=float).reshape(-1, 3),
        'test_pack': np.array(sorted(test_pack), dtype=float).reshape(-1, 4),
        'twin': np.array(sorted(twin), dtype=float).reshape(-1, 4),
        'sim_pack': np.array(sorted(sim_pack), dtype=float).reshape(-1, 4),
        'events': events,
        'sim_diagnostics': diags[-1] if diags else None,
    }


def message_counts(bag: Path, run_json: dict) -> list[dict]:
    """Per topic: messages recorded in the bag, and published where the publisher reported its
    count (the sim's result line, the bridge's exit line; a restarted sim counts from its
    restart, so its topics are left without a published figure). A global topic (/clock) with more
    recorded than this run published also carries another rig's messages (a domain shared in two
    namespaces; a Clock names no publisher): its missing count is unknown (None, `shared`)."""
    global_names = {t.name for t in contract.TOPICS.values() if t.is_global}
    from rosbags.rosbag2 import Reader
    recorded: dict[str, int] = {}
    with Reader(bag) as reader:
        for c in reader.connections:
            recorded[c.topic] = recorded.get(c.topic, 0) + c.msgcount
    published: dict[str, int] = {}
    if not run_json.get('restarts'):
        published.update(run_json.get('sim', {}).get('published', {}))
    published.update(run_json.get('bridge', {}).get('published', {}))
    rows = []
    for name in sorted(set(recorded) | set(published)):
        pub, rec = published.get(name), recorded.get(name, 0)
        shared = name in global_names and pub is not None and rec > pub
        rows.append({'topic': name, 'published': pub, 'recorded': rec,
                     'missing': None if pub is None or shared else pub - rec, 'shared': shared})
    return rows


def run_manifest(run_dir: Path) -> RunManifest:
    """The run's manifest: the one in the bag (it travels with the data), else the run directory's."""
    custom = bag_custom_data(run_dir / 'bag')
    if 'hail.manifest' in custom:
        return manifest_from_json(custom['hail.manifest'], f'{run_dir / "bag"}: hail.manifest')
    if (run_dir / MANIFEST_FILE).exists():
        return load_manifest(run_dir / MANIFEST_FILE)
    raise ConfigError(f'{run_dir}: no run manifest in the bag or the run directory')


def run_namespace(run_dir: Path, manifest: RunManifest) -> str:
    """Where the run's topics are in its bag: the recorder's namespace, else the manifest's."""
    return bag_custom_data(run_dir / 'bag').get('hail.namespace') or manifest.ros.namespace


def pure_simulation(manifest: RunManifest, duration_s: float) -> dict:
    """The Sim column: the same trial on the plant's own pack, per I/O period."""
    from hail_sim.config import trial_from_resolved
    from hail_sim.vehicles import make_plant
    from hail_sim.sim_loop import SimLoop
    rt = trial_from_resolved(manifest.resolved.model_dump(), manifest.trial.source)
    loop = SimLoop(make_plant(rt, manifest.timing.fidelity), hail=False, duration_s=duration_s)
    col = loop.plant.kernel.COL
    t, v, i = [], [], []
    while True:
        data = loop.advance(1000)
        if data is None:
            break
        t.append(data[:, col['t']].copy())
        v.append(data[:, col['v_bat']].copy())
        i.append(data[:, col['i_bat']].copy())
    e = loop.energies()
    return {'t': np.concatenate(t), 'v': np.concatenate(v), 'i': np.concatenate(i),
            'energy_j': e['battery_j'], 'charge_c': e['charge_c'], 'period_s': loop.period_ns * 1e-9}


def _run_info(m: RunManifest) -> dict:
    """What the report's header says about the run."""
    emu = m.emulator
    return {'bench': m.bench.name if m.bench else 'none', 'timing': m.timing.timing,
            'imperfections': emu.imperfections if emu else None, 'fidelity': m.timing.fidelity,
            'test_pack': (f'{m.test_pack.series}s x {m.test_pack.parallel}p {m.test_pack.cell}'
                          if m.test_pack else None),
            'sim_pack': f'{m.sim_pack.series}s x {m.sim_pack.parallel}p {m.sim_pack.cell}'}


def build_report(run_dir: str | Path, out: str | Path | None = None) -> Path:
    run_dir = Path(run_dir)
    bag = run_dir / 'bag'
    out = Path(out) if out else run_dir / 'report'
    out.mkdir(parents=True, exist_ok=True)
    manifest = run_manifest(run_dir)
    run = _run_info(manifest)
    run_json = json.loads((run_dir / 'run.json').read_text()) if (run_dir / 'run.json').exists() else {}
    n_sim, m_sim = manifest.sim_pack.series, manifest.sim_pack.parallel
    s = load_bag_series(bag, run_namespace(run_dir, manifest))
    t = s['t']
    period = manifest.timing.io_period_s
    sim_time = float(t[-1] + period) if len(t) else 0.0
    if not len(t) and len(s['sim_pack']):  # a pure run: no loop exchanges, the sim's telemetry
        sim_time = float(s['sim_pack'][-1, 0] * 1e-9)
    rows, charge_rows = [], []
    hail_j = float(np.sum(s['v_hail'] * s['i_demand']) * period) if len(t) else math.nan
    sim = pure_simulation(manifest, sim_time) if sim_time > 0 else None
    log = s['logger']
    test_scale = manifest.test_scale  # power scale test pack -> simulated pack (eq. 2.1/2.2)
    test_series = manifest.test_pack.series if manifest.test_pack else n_sim
    logger_j = logger_c = math.nan
    if len(log) >= 2:
        # each logged sample stands for its own interval (a DAQ log), clipped to the run
        lt = log[:, 0] * 1e-9
        edges = np.concatenate(([0.0], (lt[1:] + lt[:-1]) / 2, [sim_time]))
        dt_k = np.clip(np.diff(np.clip(edges, 0.0, sim_time)), 0.0, None)
        logger_j = float(np.sum(log[:, 1] * log[:, 2] * dt_k)) * test_scale
        logger_c = float(np.sum(log[:, 2] * dt_k))
    e_sim = sim['energy_j'] if sim else math.nan
    wh = 1 / 3600.0
    rows.append({
        'trial': manifest.trial.name, 'timing': run.get('timing'),
        'imperfections': run.get('imperfections'), 'sim_time_s': round(sim_time, 3),
        'E_HAIL_Wh': hail_j * wh, 'E_logger_Wh': logger_j * wh, 'E_Sim_Wh': e_sim * wh,
        'err_HAIL_vs_Sim_pct': _err(hail_j, e_sim), 'err_logger_vs_Sim_pct': _err(logger_j, e_sim),
        'err_HAIL_vs_logger_pct': _err(hail_j, logger_j)})
    hail_c = float(np.sum(s['i_demand']) * period) / m_sim if len(t) else math.nan
    sim_c = sim['charge_c'] / m_sim if sim else math.nan
    # the real pack's charge as the bridge measured it at every reply (the load's current only
    # changes when a command arrives, so between replies it holds): the seed's "Real Pack". The
    # 2 s logger samples a fast drive cycle too sparsely for a charge count of its own.
    meas = np.nan_to_num(s['i_measured'], nan=0.0)
    measured_c = float(np.sum(meas) * period) / m_sim if len(t) else math.nan
    charge_rows.append({'trial': rows[0]['trial'], 'Q_HAIL_C': hail_c, 'Q_measured_C': measured_c,
                        'Q_logger_C': logger_c, 'Q_Sim_C': sim_c, 'err_HAIL_vs_Sim_pct': _err(hail_c, sim_c),
                        'err_measured_vs_Sim_pct': _err(measured_c, sim_c),
                        'err_logger_vs_Sim_pct': _err(logger_c, sim_c)})
    for name, table in (('energy.csv', rows), ('charge.csv', charge_rows)):
        with open(out / name, 'w', newline='') as f:
            w = csv.DictWriter(f, fieldnames=list(table[0]))
            w.writeheader()
            w.writerows(table)
    plots = _plots(out, s, sim, test_scale, n_sim / test_series, m_sim)
    published = run_json.get('sim', {}).get('periods')
    counts = message_counts(bag, run_json)
    md = _markdown(rows[0], charge_rows[0], s, run, run_json, plots, period, published, counts)
    (out / 'report.md').write_text(md)
    (out / 'report.json').write_text(json.dumps({
        'messages': counts,
        'energy': rows[0], 'charge': charge_rows[0], 'unanswered_demands': s['unanswered'],
        'recorded_exchanges': int(len(t)), 'answered_exchanges': s['answered'], 'sim_exchanges': published,
        'sim_own_hail_Wh': run_json.get('sim', {}).get('hail_j', math.nan) * wh}, indent=2))
    return out


def _plots(out: Path, s: dict, sim: dict | None, p_scale: float, v_scale: float, m: int) -> list[str]:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    t = s['t']
    log = s['logger']
    lt = log[:, 0] * 1e-9 if len(log) else np.array([])
    made = []
    if not len(t):
        return made
    close = min(60.0, t[-1] * 0.1 if t[-1] > 0 else 1.0)
    series = {
        'voltage': ('pack voltage [V]', t, s['v_hail'], lt, log[:, 1] * v_scale if len(log) else lt,
                    sim['v'] if sim else None),
        'current': ('pack current [A]', t, s['i_demand'], lt, log[:, 2] * m if len(log) else lt,
                    sim['i'] if sim else None),
        'power': ('pack power [W]', t, s['v_hail'] * s['i_demand'], lt,
                  log[:, 1] * log[:, 2] * p_scale if len(log) else lt, sim['v'] * sim['i'] if sim else None),
    }
    for name, (label, th, yh, tl, yl, ys) in series.items():
        for suffix, xmax in (('', None), ('_startup', close)):
            fig, ax = plt.subplots(figsize=(9, 4.5))
            if sim is not None:
                ax.plot(sim['t'] - sim['period_s'], ys, lw=0.8, label='Sim (pure simulation)')
            ax.plot(th, yh, lw=0.8, label='HAIL (bench voltage x demanded current)' if name == 'power'
                    else 'HAIL')
            if len(tl):
                ax.plot(tl, yl, 'o-', ms=3, lw=0.8, label='logger (every 2 s, scaled)')
            ax.set_xlabel('sim time [s]')
            ax.set_ylabel(label)
            if xmax:
                ax.set_xlim(0, xmax)
            ax.grid(True, alpha=0.3)
            ax.legend(loc='best')
            ax.set_title(f'{name}{" (startup)" if xmax else ""}')
            fig.tight_layout()
            fn = f'{name}{suffix}.png'
            fig.savefig(out / fn, dpi=110)
            plt.close(fig)
            made.append(fn)
    return made


def _fmt(v) -> str:
    return f'{v:.4f}' if isinstance(v, float) else str(v)


def _markdown(e: dict, q: dict, s: dict, run: dict, run_json: dict, plots: list[str], period: float,
              published, counts: list[dict]) -> str:
    lines = [f"# HAIL trial report: {e['trial']}", '',
             f"Outcome: **{run_json.get('outcome', 'unknown')}** ({run_json.get('reason', '')}). "
             f"Bench: {run.get('bench')}, timing: {run.get('timing')}, imperfections: "
             f"{run.get('imperfections')}, fidelity: {run.get('fidelity')}, "
             f"I/O period {period * 1e3:.6g} ms, "
             f"sim time {e['sim_time_s']:.1f} s, restarts: {run_json.get('restarts', 0)}. "
             f"Simulated pack {run.get('sim_pack')}, test pack {run.get('test_pack')}.", '',
             '## Energy (as seed tables 4.4-4.7)', '',
             '| trial | HAIL [Wh] | logger [Wh] | Sim [Wh] | HAIL vs Sim [%] | logger vs Sim [%] '
             '| HAIL vs logger [%] |',
             '|---|---|---|---|---|---|---|',
             f"| {e['trial']} | {_fmt(e['E_HAIL_Wh'])} | {_fmt(e['E_logger_Wh'])} | {_fmt(e['E_Sim_Wh'])} | "
             f"{_fmt(e['err_HAIL_vs_Sim_pct'])} | {_fmt(e['err_logger_vs_Sim_pct'])} | "
             f"{_fmt(e['err_HAIL_vs_logger_pct'])} |", '',
             '## Charge withdrawn from one string (as seed table 3.3)', '',
             '| trial | HAIL [C] | measured [C] | logger [C] | Sim [C] | HAIL vs Sim [%] '
             '| measured vs Sim [%] | logger vs Sim [%] |',
             '|---|---|---|---|---|---|---|---|',
             '| ' + ' | '.join([q['trial']] + [_fmt(q[k]) for k in (
                 'Q_HAIL_C', 'Q_measured_C', 'Q_logger_C', 'Q_Sim_C', 'err_HAIL_vs_Sim_pct',
                 'err_measured_vs_Sim_pct', 'err_logger_vs_Sim_pct')]) + ' |', '',
             'HAIL: the demanded charge; measured: the test pack\'s current as the bridge read it at each '
             'reply, scaled to one string; logger: the 2 s logger.', '',
             f"Loop exchanges in the bag: {s['answered']} answered, {s['unanswered']} unanswered"
             + (f"; the sim made {published}" if published is not None else '') + '.'
             + (' **The bag misses demands: the table above is computed from what was recorded; '
                f"the sim's own HAIL energy is {run_json['sim']['hail_j'] / 3600:.4f} Wh.**"
                if published is not None and published != len(s['t']) else '')
             + (' Unanswered demands are missed exchanges (realtime: the reply came too late and '
                'the sim held the last bench voltage); the HAIL figures hold it the same way.'
                if s['unanswered'] else ''), '',
             '## Messages published and recorded', '',
             '| topic | published | recorded | missing |', '|---|---|---|---|']
    for c in counts:
        lines.append(f"| `{c['topic']}` | {'-' if c['published'] is None else c['published']} | "
                     f"{c['recorded']} | {'-' if c['missing'] is None else c['missing']} |")
    lines += ['', '"-": several publishers, or the publisher did not report its count'
              + ('; a global topic with more recorded than published also carries another rig of '
                 'the domain (its own losses cannot be told)' if any(c['shared'] for c in counts) else '')
              + '.', '',
              '## Timing', '']
    d = s['sim_diagnostics']
    if d is not None:
        lines += ['| quantity | value |', '|---|---|'] + [f'| {k} | {v} |' for k, v in d.values]
    sim_res = run_json.get('sim', {})
    if sim_res:
        lines += ['', f"Wall time {sim_res.get('wall_s', 0):.1f} s for {sim_res.get('sim_time_s', 0):.1f} s "
                  f"of sim time; missed exchanges {sim_res.get('missed_exchanges', 0)}."]
        if 'timing_stats' in sim_res:
            ts = sim_res['timing_stats']
            lines += [f"Lateness p50 {ts['p50_us']:.1f} us, p99 {ts['p99_us']:.1f} us, max "
                      f"{ts['max_us']:.1f} us, overruns {ts['overruns']}; scheduling "
                      f"{sim_res.get('scheduling', {}).get('scheduler', 'default')}."]
    # the supervisor stamps its events with wall time (it has no sim clock)
    lines += ['', '## Supervisor events', '', '| UTC | level | event | message |', '|---|---|---|---|']
    for stamp, ev in s['events']:
        utc = time.strftime('%Y-%m-%d %H:%M:%S', time.gmtime(stamp // 10**9))
        utc += f'.{stamp // 10**6 % 1000:03d}'
        lines.append(f'| {utc} | {ev.level.name} | {ev.name} | {ev.message.replace("|", "/")} |')
    lines += ['', '## Plots', ''] + [f'![{p}]({p})' for p in plots]
    return '\n'.join(lines) + '\n'
