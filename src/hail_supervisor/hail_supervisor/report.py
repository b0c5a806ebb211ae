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

A run that went back to a snapshot (a sim restarted in the trial, a trial resumed with `hail trial
--resume`: run.json's `rewinds`) recorded the stretch between that snapshot and the interruption
twice; what was recorded before the rewind and is stamped at or after its snapshot's sim time is
the abandoned branch and is dropped, so every segment of the bag is read in order and each period
counted once. The report says how the run was interrupted and for how long the bench paused.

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

from .bag import TYPESTORE, bag_custom_data, read_bag


def _err(a: float, b: float) -> float:
    return abs(a - b) / abs(b) * 100.0 if b else math.nan


def rewind_cut(rewinds):
    """For run.json's `rewinds`: ``cut(log_ns)``, the sim stamp (ns) from which a message recorded
    at wall time ``log_ns`` belongs to an abandoned branch (the earliest snapshot a later rewind
    went back to; none: no cut)."""
    import bisect
    points = sorted((int(w['wall_ns']), round(float(w['sim_time_s']) * 1e9)) for w in rewinds)
    walls = [w for w, _ in points]
    later_min = [math.inf] * (len(points) + 1)  # the earliest sim time of the rewinds from i on
    for i in range(len(points) - 1, -1, -1):
        later_min[i] = min(points[i][1], later_min[i + 1])
    return lambda log_ns: later_min[bisect.bisect_right(walls, log_ns)]


def load_bag_series(bag: Path, namespace: str = contract.DEFAULT_NAMESPACE, run_id: str = '',
                    rewinds=()) -> dict:
    """The bag's loop, telemetry, logger and event streams (those of ``namespace``; the events of
    run ``run_id`` if given, as another trial's supervisor in the namespace publishes there too) as
    arrays / lists; with ``rewinds`` (run.json's), without the abandoned branches."""
    names = {t.full_name(namespace): k for k, t in contract.TOPICS.items()}
    # stamped in sim time, or the logger's (on the emulated bench it follows the emulator, which
    # a rewind restores with the snapshot): these repeat after a rewind
    rewound = {k for k, b in contract.STAMP_BASE.items() if b in ('sim', 'logger')}
    cut = rewind_cut(rewinds) if rewinds else None
    dropped = 0
    demands, feedback, logger, test_pack, twin, events, diags = {}, {}, {}, [], [], [], []
    conflicting = 0  # demands of a stamp already recorded with another current
    sim_pack = []
    for topic, _, log_ns, msg in read_bag(bag):
        key = names.get(topic)
        if key is None:
            continue
        rec = convert.from_msg(key, msg)
        if cut is not None and key in rewound and rec.stamp_ns >= cut(log_ns):
            dropped += 1
            continue
        if key == 'pack_current_demand':
            # the first one of a stamp: a sim's own re-send repeats it; another publisher's (a
            # forger's, which the bridge never obeys) is counted, not taken
            if rec.stamp_ns in demands and demands[rec.stamp_ns][0] != rec.current_a:
                conflicting += 1
            demands.setdefault(rec.stamp_ns, (rec.current_a, rec.twin_voltage_v))
        elif key == 'pack_feedback':
            feedback.setdefault(rec.stamp_ns, (rec.voltage_v, rec.current_a, rec.temperature_c))
        elif key == 'pack_current_demand_block':   # block-streamed realtime: per sample
            for d in rec.samples:
                demands.setdefault(d.stamp_ns, (d.current_a, d.twin_voltage_v))
        elif key == 'pack_feedback_block':
            for f in rec.samples:
                feedback.setdefault(f.stamp_ns, (f.voltage_v, f.current_a, f.temperature_c))
        elif key == 'logger_pack_state':
            # one sample once: a bridge restored from a snapshot reads the restored logger's
            # samples again (the same stamps and values; seen after a resume)
            logger.setdefault(rec.stamp_ns, (rec.voltage_v, rec.current_a))
        elif key == 'test_pack_state':
            test_pack.append((rec.stamp_ns, rec.voltage_v, rec.current_a, rec.temperature_c))
        elif key == 'sim_pack_state':
            sim_pack.append((rec.stamp_ns, rec.voltage_v, rec.current_a, rec.soc))
        elif key == 'twin_pack_state':
            twin.append((rec.stamp_ns, rec.voltage_v, rec.current_a, rec.soc))
        elif key == 'events':
            events += [(rec.stamp_ns, e) for e in rec.entries
                       if not run_id or dict(e.values).get('run_id', run_id) == run_id]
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
        # how long the load held each demand: to the next one (realtime: the periods a late tick
        # skipped have no demand of their own, the load held the previous one through them)
        'held_periods': np.diff(stamps, append=stamps[-1] + 1) if len(stamps) else stamps,
        'i_demand': np.array([demands[s][0] for s in stamps]),
        'v_twin': v_twin,
        'v_hail': v_hail,
        'i_measured': np.where(held >= 0, fb[np.maximum(held, 0), 1] if len(fb) else np.nan, np.nan),
        'answered': len(set(demands) & set(feedback)),
        'unanswered': len(set(demands) - set(feedback)),
        'conflicting_demands': conflicting,
        # every reply as the bridge published it: stamp, V, A, degC (the BDF export's hail source)
        'feedback': np.array([(st, *feedback[st]) for st in fb_stamps], dtype=float).reshape(-1, 4),
        'logger': np.array(sorted((t, *vi) for t, vi in logger.items()), dtype=float).reshape(-1, 3),
        'test_pack': np.array(sorted(test_pack), dtype=float).reshape(-1, 4),
        'twin': np.array(sorted(twin), dtype=float).reshape(-1, 4),
        'sim_pack': np.array(sorted(sim_pack), dtype=float).reshape(-1, 4),
        'events': events,
        'sim_diagnostics': diags[-1] if diags else None,
        'rewound_messages': dropped,
    }


def message_counts(bag: Path, run_json: dict) -> list[dict]:
    """Per topic: messages recorded in the bag, and published where the publisher reported its
    count (the sim's result line, the bridge's exit line). A run that went back to a snapshot (a
    restart, a resume) has its topics left without a published figure: its last sim and bridge
    count from there, and the bag holds the overlap twice. A global topic (/clock) with more
    recorded than this run published also carries another rig's messages (a domain shared in two
    namespaces; a Clock names no publisher): its missing count is unknown (None, `shared`)."""
    global_names = {t.name for t in contract.TOPICS.values() if t.is_global}
    from rosbags.rosbag2 import Reader
    recorded: dict[str, int] = {}
    with Reader(bag) as reader:
        for c in reader.connections:
            recorded[c.topic] = recorded.get(c.topic, 0) + c.msgcount
    published: dict[str, int] = {}
    if not (run_json.get('restarts') or run_json.get('resumes') or run_json.get('rewinds')):
        published.update(run_json.get('sim', {}).get('published', {}))
        published.update(run_json.get('bridge', {}).get('published', {}))
    rows = []
    for name in sorted(set(recorded) | set(published)):
        pub, rec = published.get(name), recorded.get(name, 0)
        shared = name in global_names and pub is not None and rec > pub
        rows.append({'topic': name, 'published': pub, 'recorded': rec,
                     'missing': None if pub is None or shared else pub - rec, 'shared': shared})
    return rows


def bag_manifest(bag: Path) -> RunManifest | None:
    """The manifest a bag carries: its custom data's `hail.manifest`, else the recorded
    supervisor/run_manifest message (which a conversion such as rosbags-convert keeps; it drops the
    custom data). None if it has neither."""
    custom = bag_custom_data(bag)
    if 'hail.manifest' in custom:
        return manifest_from_json(custom['hail.manifest'], f'{bag}: hail.manifest')
    from rosbags.rosbag2 import Reader
    suffix = '/' + contract.TOPICS['run_manifest'].name
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic.endswith(suffix) and c.msgcount]
        if len({c.topic for c in conns}) > 1:
            raise ConfigError(f'{bag}: the manifests of several rigs ({sorted({c.topic for c in conns})}); '
                              'which run is this?')
        for conn, _, raw in reader.messages(connections=conns):
            text = TYPESTORE.deserialize_cdr(raw, conn.msgtype).data
            return manifest_from_json(text, f'{bag}: {conn.topic}')
    return None


def run_manifest(run_dir: Path) -> RunManifest:
    """The run's manifest: the one in the bag (it travels with the data), else the run directory's."""
    carried = bag_manifest(run_dir / 'bag')
    if carried is not None:
        return carried
    if (run_dir / MANIFEST_FILE).exists():
        return load_manifest(run_dir / MANIFEST_FILE)
    raise ConfigError(f'{run_dir}: no run manifest in the bag or the run directory')


def run_namespace(run_dir: Path, manifest: RunManifest) -> str:
    """Where the run's topics are in its bag: the recorder's namespace, else the manifest's."""
    return bag_custom_data(run_dir / 'bag').get('hail.namespace') or manifest.ros.namespace


def sim_start_soc(run_json: dict) -> float | None:
    """The SOC the run's sim pack started from where the trial took it from the test pack
    (initial_soc_from: test_pack_ocv; the sim's result says which), else None: the vehicle's."""
    got = (run_json.get('sim') or {}).get('initial_soc') or {}
    return float(got['soc']) if got.get('source') == 'test_pack_ocv' else None


def pure_simulation(manifest: RunManifest, duration_s: float, initial_soc: float | None = None) -> dict:
    """The Sim column: the same trial on the plant's own pack, per I/O period, from the run's
    initial SOC (``initial_soc``: where the run's sim started, if not at the vehicle's)."""
    from hail_sim.config import trial_from_resolved, with_initial_soc
    from hail_sim.vehicles import make_plant
    from hail_sim.sim_loop import SimLoop
    rt = trial_from_resolved(manifest.resolved.model_dump(), manifest.trial.source)
    if initial_soc is not None:
        rt = with_initial_soc(rt, initial_soc)
    loop = SimLoop(make_plant(rt, manifest.timing.fidelity), hail=False, duration_s=duration_s)
    col = loop.plant.kernel.COL
    names = ('t', 'v_bat', 'i_bat', 'soc', 'temp_c')
    parts = {k: [] for k in names}
    while True:
        data = loop.advance(1000)
        if data is None:
            break
        for k in names:
            parts[k].append(data[:, col[k]].copy())
    out = {k: np.concatenate(v) for k, v in parts.items()}
    e = loop.energies()
    return {'t': out['t'], 'v': out['v_bat'], 'i': out['i_bat'], 'soc': out['soc'], 'temp_c': out['temp_c'],
            'energy_j': e['battery_j'], 'charge_c': e['charge_c'], 'period_s': loop.period_ns * 1e-9}


def _run_info(m: RunManifest) -> dict:
    """What the report's header says about the run."""
    emu = m.emulator
    return {'bench': m.bench.name if m.bench else 'none', 'timing': m.timing.timing,
            'imperfections': emu.imperfections if emu else None, 'fidelity': m.timing.fidelity,
            'test_pack': (f'{m.test_pack.series}s x {m.test_pack.parallel}p {m.test_pack.cell}'
                          if m.test_pack else None),
            'sim_pack': f'{m.sim_pack.series}s x {m.sim_pack.parallel}p {m.sim_pack.cell}'}


def runner_outcome(run_json: dict) -> dict:
    """run.json as the report tells it: one that still says `running` while its runner
    (`runner_pid`) is gone is a run whose runner died (the file is rewritten at every change: what
    it holds is true up to then)."""
    pid = run_json.get('runner_pid')
    if run_json.get('outcome') != 'running' or not pid:
        return run_json
    from hail_msgs_py.lifeline import hail_process_alive
    if hail_process_alive(pid):
        return run_json
    was = f" (its last reason: {run_json['reason']})" if run_json.get('reason') else ''
    return {**run_json, 'outcome': 'runner died',
            'reason': f'the trial runner (pid {pid}) died during the run: run.json still says '
                      f'running{was}'}


def build_report(run_dir: str | Path, out: str | Path | None = None) -> Path:
    run_dir = Path(run_dir)
    bag = run_dir / 'bag'
    out = Path(out) if out else run_dir / 'report'
    out.mkdir(parents=True, exist_ok=True)
    manifest = run_manifest(run_dir)
    run = _run_info(manifest)
    run_json = runner_outcome(json.loads((run_dir / 'run.json').read_text())
                              if (run_dir / 'run.json').exists() else {})
    n_sim, m_sim = manifest.sim_pack.series, manifest.sim_pack.parallel
    s = load_bag_series(bag, run_namespace(run_dir, manifest), manifest.run_id, run_json.get('rewinds', ()))
    t = s['t']
    period = manifest.timing.io_period_s
    sim_time = float(t[-1] + period) if len(t) else 0.0
    if not len(t) and len(s['sim_pack']):  # a pure run: no loop exchanges, the sim's telemetry
        sim_time = float(s['sim_pack'][-1, 0] * 1e-9)
    rows, charge_rows = [], []
    if len(t):   # each demand over the periods the load held it (integer ns: exact)
        s['held_periods'] = np.maximum(1, s['held_periods'] // manifest.timing.io_period_ns)
    hold = s['held_periods']
    hail_j = float(np.sum(s['v_hail'] * s['i_demand'] * hold) * period) if len(t) else math.nan
    sim = pure_simulation(manifest, sim_time, sim_start_soc(run_json)) if sim_time > 0 else None
    log = s['logger'] = s['logger'][s['logger'][:, 0] * 1e-9 <= sim_time]   # the run's only
    test_scale = manifest.test_scale  # power scale test pack -> simulated pack (eq. 2.1/2.2)
    test_series = manifest.test_pack.series if manifest.test_pack else n_sim
    logger_j = logger_c = sampled_j = math.nan
    if len(log) >= 2:
        # each logged sample stands for its own interval (a DAQ log), clipped to the run
        lt = log[:, 0] * 1e-9
        edges = np.concatenate(([0.0], (lt[1:] + lt[:-1]) / 2, [sim_time]))
        dt_k = np.clip(np.diff(np.clip(edges, 0.0, sim_time)), 0.0, None)
        logger_j = float(np.sum(log[:, 1] * log[:, 2] * dt_k)) * test_scale
        logger_c = float(np.sum(log[:, 2] * dt_k))
        if sim is not None:
            # the logger's own sampling error: the Sim's power at the logger's stamps, held the
            # same way, against the Sim's energy (what a perfect logger would read off)
            k = np.clip((lt / sim['period_s']).astype(np.int64), 0, len(sim['v']) - 1)
            sampled_j = float(np.sum(sim['v'][k] * sim['i'][k] * dt_k))
    e_sim = sim['energy_j'] if sim else math.nan
    wh = 1 / 3600.0
    rows.append({
        'trial': manifest.trial.name, 'timing': run.get('timing'),
        'imperfections': run.get('imperfections'), 'sim_time_s': round(sim_time, 3),
        'E_HAIL_Wh': hail_j * wh, 'E_logger_Wh': logger_j * wh, 'E_Sim_Wh': e_sim * wh,
        'err_HAIL_vs_Sim_pct': _err(hail_j, e_sim), 'err_logger_vs_Sim_pct': _err(logger_j, e_sim),
        'err_HAIL_vs_logger_pct': _err(hail_j, logger_j),
        'err_Sim_at_logger_stamps_pct': _err(sampled_j, e_sim)})
    hail_c = float(np.sum(s['i_demand'] * hold) * period) / m_sim if len(t) else math.nan
    sim_c = sim['charge_c'] / m_sim if sim else math.nan
    # the real pack's charge as the bridge measured it at every reply (the load's current only
    # changes when a command arrives, so between replies it holds): the seed's "Real Pack". The
    # 2 s logger samples a fast drive cycle too sparsely for a charge count of its own.
    meas = np.nan_to_num(s['i_measured'], nan=0.0)
    measured_c = float(np.sum(meas * hold) * period) / m_sim if len(t) else math.nan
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
    if published is not None:   # periods run held (realtime, a late tick) sent no demand
        published -= (run_json['sim'].get('lateness') or {}).get('held_periods', 0)
    counts = message_counts(bag, run_json)
    md = _markdown(rows[0], charge_rows[0], s, run, run_json, plots, period, published, counts)
    (out / 'report.md').write_text(md)
    (out / 'report.json').write_text(json.dumps({
        'messages': counts,
        'energy': rows[0], 'charge': charge_rows[0], 'unanswered_demands': s['unanswered'],
        'conflicting_demands': s['conflicting_demands'],
        'recorded_exchanges': int(len(t)), 'answered_exchanges': s['answered'], 'sim_exchanges': published,
        'rewinds': run_json.get('rewinds', []), 'rewound_messages': s['rewound_messages'],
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


def _interruptions(run_json: dict, dropped: int) -> list[str]:
    """Markdown lines on the run's rewinds (none: no lines)."""
    rewinds = run_json.get('rewinds') or []
    if not rewinds:
        return []
    lines = ['## Interruptions', '', '| kind | from snapshot | back to sim [s] | the run had reached sim [s] '
             '| paused [s] | paused (UTC) |', '|---|---|---|---|---|---|']
    for w in rewinds:
        paused = (f"{w['paused_from_utc']} to {w['paused_to_utc']}" if w.get('paused_from_utc')
                  and w.get('paused_to_utc') else '-')
        reached, pause = w.get('reached_sim_s'), w.get('pause_s')
        lines.append(f"| {w['kind']} | {w['snapshot']} | {w['sim_time_s']:.3f} | "
                     f"{'-' if reached is None else f'{reached:.3f}'} | "
                     f"{'-' if pause is None else f'{pause:.1f}'} | {paused} |")
    lines += ['', f'restart: a lost sim started again from its snapshot within the trial; resume: the '
              f'trial continued by `hail trial --resume` after its runner died (the outcome above is the '
              f'last attempt\'s). What was recorded between a snapshot and its interruption is replaced '
              f'by the run from the snapshot: {dropped} messages of the abandoned stretches are left out '
              f'of every figure here.', '']
    return lines


def lateness_text(lat: dict) -> str:
    """The report's lateness sentence, from the sim's result `lateness` (OverrunPolicy.report)."""
    held = lat.get('held_periods', 0)
    text = (f"Lateness (overrun policy {lat['policy']}): {lat['overrun_ticks']} late ticks; the "
            f"load held a set point at most {lat['worst_hold_ms']:.1f} ms beyond its period")
    if held:
        text += (f"; {held} periods the clock skipped meanwhile were run afterwards on the current "
                 f"the load held ({lat['held_charge_c']:.4f} C, {lat['held_energy_j']:.3f} J: the "
                 f"twin follows the pack, sim time stays wall time)")
    text += (f". Lateness error, where the pack's current differed from the plant's demand: "
             f"{lat['charge_error_c']:.4f} C ({lat['charge_error_pct']:.4f} % of the "
             f"{lat['charge_c']:.2f} C moved)")
    if 'energy_error_j' in lat:
        text += (f", {lat['energy_error_j']:.4f} J ({lat['energy_error_pct']:.4f} % of "
                 f"{lat['energy_j']:.1f} J), summed as absolute values (a bound); signed, what the "
                 f"pack moved beyond the demands: {lat['net_charge_error_c']:+.4f} C, "
                 f"{lat['net_energy_error_j']:+.4f} J")
    return text + '.'


def _fmt(v) -> str:
    return f'{v:.4f}' if isinstance(v, float) else str(v)


def _start_text(run_json: dict) -> str:
    """Where the sim pack started, when not at the vehicle's SOC (the Sim column starts there too)."""
    got = (run_json.get('sim') or {}).get('initial_soc') or {}
    if got.get('source') != 'test_pack_ocv':
        return ''
    return (f" The sim pack started at SOC {got['soc']:.4f}, where its cell's open-circuit voltage reads "
            f"the test pack's at activation ({got['open_circuit_cell_v']:.4f} V a cell; the vehicle's "
            f"initial SOC is {got['vehicle_soc']:g}): the Sim column starts there too.")


def _markdown(e: dict, q: dict, s: dict, run: dict, run_json: dict, plots: list[str], period: float,
              published, counts: list[dict]) -> str:
    held_periods = (run_json.get('sim', {}).get('lateness') or {}).get('held_periods', 0)
    lines = [f"# HAIL trial report: {e['trial']}", '',
             f"Outcome: **{run_json.get('outcome', 'unknown')}** ({run_json.get('reason', '')}). "
             f"Bench: {run.get('bench')}, timing: {run.get('timing')}, imperfections: "
             f"{run.get('imperfections')}, fidelity: {run.get('fidelity')}, "
             f"I/O period {period * 1e3:.6g} ms, "
             f"sim time {e['sim_time_s']:.1f} s, restarts: {run_json.get('restarts', 0)}, "
             f"resumes: {run_json.get('resumes', 0)}. "
             f"Simulated pack {run.get('sim_pack')}, test pack {run.get('test_pack')}."
             + _start_text(run_json), '',
             *_interruptions(run_json, s['rewound_messages']),
             '## Energy (as seed tables 4.4-4.7)', '',
             '| trial | HAIL [Wh] | logger [Wh] | Sim [Wh] | HAIL vs Sim [%] | logger vs Sim [%] '
             '| HAIL vs logger [%] |',
             '|---|---|---|---|---|---|---|',
             f"| {e['trial']} | {_fmt(e['E_HAIL_Wh'])} | {_fmt(e['E_logger_Wh'])} | {_fmt(e['E_Sim_Wh'])} | "
             f"{_fmt(e['err_HAIL_vs_Sim_pct'])} | {_fmt(e['err_logger_vs_Sim_pct'])} | "
             f"{_fmt(e['err_HAIL_vs_logger_pct'])} |", '',
             f"The logger's own sampling error: the Sim's power sampled at the logger's stamps and "
             f"held as the logger's samples are reads {_fmt(e['err_Sim_at_logger_stamps_pct'])} % "
             "from the Sim's energy; logger vs Sim beyond that is the bench's and the logger's "
             "sensors'. The logger's stamps are sim time (the bridge maps its clock).", '',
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
             + (f" {held_periods} periods have no demand of their own: the clock skipped them "
                'while the sim was late (realtime), the load held the previous demand through them, '
                'the sim ran them on it, and the HAIL figures hold it the same way.'
                if held_periods else '')
             + (' **The bag misses demands: the table above is computed from what was recorded; '
                f"the sim's own HAIL energy is {run_json['sim']['hail_j'] / 3600:.4f} Wh.**"
                if published is not None and published != len(s['t']) else '')
             + (' Unanswered demands are missed exchanges (realtime: the reply came too late and '
                'the sim held the last bench voltage); the HAIL figures hold it the same way.'
                if s['unanswered'] else '')
             + (f" **{s['conflicting_demands']} recorded demands repeat a stamp with another current "
                '(another publisher on the demand topic, which the bridge does not obey): the first '
                'of each stamp is used.**' if s['conflicting_demands'] else ''), '',
             '## Messages published and recorded', '',
             '| topic | published | recorded | missing |', '|---|---|---|---|']
    for c in counts:
        lines.append(f"| `{c['topic']}` | {'-' if c['published'] is None else c['published']} | "
                     f"{c['recorded']} | {'-' if c['missing'] is None else c['missing']} |")
    lines += ['', '"-": several publishers, the publisher did not report its count, or the run went '
              'back to a snapshot (its last sim and bridge count from there)'
              + ('; a global topic with more recorded than published also carries another rig of '
                 'the domain (its own losses cannot be told)' if any(c['shared'] for c in counts) else '')
              + '.', '',
              '## Timing', '']
    d = s['sim_diagnostics']
    if d is not None:
        lines += ['| quantity | value |', '|---|---|'] + [f'| {k} | {v} |' for k, v in d.values]
    sim_res = run_json.get('sim', {})
    if sim_res:
        missed = sim_res.get('missed_exchanges', 0)
        lines += ['', f"Wall time {sim_res.get('wall_s', 0):.1f} s for {sim_res.get('sim_time_s', 0):.1f} s "
                  f"of sim time"
                  + (' (the last sim process\'s: it ran on from a snapshot; the whole trial\'s wall time '
                     f"{run_json.get('wall_s', 0):.1f} s)" if sim_res.get('resumed_from') else '')
                  + f"; missed exchanges {missed}"
                  + (f" of {sim_res.get('periods', 0)} periods" if missed else '') + '. A missed '
                  'exchange is a period the sim ran without that period\'s reply from the bench (in '
                  'realtime the reply came after the period\'s deadline, or never), on the last bench '
                  'voltage it had; a late reply is still recorded, and counted answered above.'
                  + (f" Kernel compile or cache load before the run: {sim_res['compile_s']:.1f} s."
                     if sim_res.get('compile_s', 0) > 0.5 else '')]
        lat = sim_res.get('lateness')
        if lat:
            lines += [lateness_text(lat)]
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
