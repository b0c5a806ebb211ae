"""A run's data in the Battery Data Format (BDF, the Battery Data Alliance's time-series table).

    hail export <run dir> [--format csv|parquet] [--source hail|logger|sim ...] [--out DIR]

One file per source, each the data of one test object (BDF: one cell, or here one pack, a file):

- hail: the bridge's pack feedback (`bridge/pack_feedback`), one row per reply: the test pack's
  voltage and current as the bridge read them, scaled to the simulated pack (what the sim ran on);
- logger: the independent 2 s logger (`bridge/logger`) on the test pack, unscaled;
- sim: the pure simulation of the same trial on the plant's own pack model (the report's Sim
  column), one row per I/O period.

Columns and units are the BDF's preferred labels (`Test Time / s`, `Voltage / V`, `Current / A`,
...). BDF's current is positive when it charges the test object; HAIL's records count discharge
positive (docs/contract.md), so the sign is flipped here. The running integrals (`Net Capacity / Ah`,
`Net Energy / Wh`, charging and discharging) hold each row over the interval it stands for, as the
report does (an I/O period for hail and sim; for the logger from the midpoints to its neighbours,
clipped to the run), and each row's value includes its own interval: the last row is the run's
total, the report's figure. Each file has a metadata sidecar `<name>.bdf.metadata.json` (BDF keeps
metadata beside the table): run id, trial, mission, the pack and cell, the source and its scale.
CSV (`.bdf.csv`: a header row of the labels, NaN left empty) or Parquet (`.bdf.parquet`, pyarrow;
float64 columns, the counts int64, the metadata also in the file's schema metadata, key `bdf`).
"""

from __future__ import annotations

import csv
import json
import math
import sys
from pathlib import Path

import numpy as np

from hail_msgs_py.configio import ConfigError

# the BDF's preferred labels (required: time, voltage, current; recommended: cycle and step counts)
TEST_TIME = 'Test Time / s'
VOLTAGE = 'Voltage / V'
CURRENT = 'Current / A'
CYCLE = 'Cycle Count / 1'
STEP = 'Step Count / 1'
TEMPERATURE = 'Temperature T1 / degC'
POWER = 'Power / W'
CHARGING_CAPACITY = 'Charging Capacity / Ah'
DISCHARGING_CAPACITY = 'Discharging Capacity / Ah'
NET_CAPACITY = 'Net Capacity / Ah'
CHARGING_ENERGY = 'Charging Energy / Wh'
DISCHARGING_ENERGY = 'Discharging Energy / Wh'
NET_ENERGY = 'Net Energy / Wh'
COLUMNS = (TEST_TIME, VOLTAGE, CURRENT, CYCLE, STEP, TEMPERATURE, POWER, CHARGING_CAPACITY,
           DISCHARGING_CAPACITY, NET_CAPACITY, CHARGING_ENERGY, DISCHARGING_ENERGY, NET_ENERGY)
SOURCES = ('hail', 'logger', 'sim')


class RunData:
    """What export and compare read of a run directory, once: its manifest, run.json (as the
    report tells it), the bag's series without rewound branches, and the report's figures."""

    def __init__(self, run_dir: str | Path):
        from .report import (build_report, load_bag_series, run_manifest, run_namespace,
                             runner_outcome)
        self.dir = Path(run_dir)
        if not (self.dir / 'bag' / 'metadata.yaml').exists():
            raise ConfigError(f'{self.dir}: not a run directory (no bag/metadata.yaml)')
        self.manifest = m = run_manifest(self.dir)
        rj = self.dir / 'run.json'
        self.run_json = runner_outcome(json.loads(rj.read_text()) if rj.exists() else {})
        self.series = load_bag_series(self.dir / 'bag', run_namespace(self.dir, m), m.run_id,
                                      self.run_json.get('rewinds', ()))
        report = self.dir / 'report' / 'report.json'
        if not report.exists():
            build_report(self.dir)
        self.report = json.loads(report.read_text())
        self.period_s = m.timing.io_period_s
        self.sim_time_s = float(self.report['energy']['sim_time_s'])
        self._sim = None

    @property
    def sim(self) -> dict | None:
        """The pure simulation of the run (the report's Sim), computed on first use."""
        if self._sim is None and self.sim_time_s > 0:
            from .report import pure_simulation, sim_start_soc
            self._sim = pure_simulation(self.manifest, self.sim_time_s, sim_start_soc(self.run_json))
        return self._sim


def _pack(spec) -> dict:
    return {'cell': spec.cell, 'series': spec.series, 'parallel': spec.parallel}


def source_table(run: RunData, source: str) -> tuple[dict[str, np.ndarray], dict]:
    """One source's BDF columns (label -> array) and its metadata."""
    m, s = run.manifest, run.series
    meta = {'format': 'Battery Data Format (Battery Data Alliance), preferred labels',
            'current_sign': 'positive charges the test object (BDF); HAIL records count discharge '
                            'positive, flipped here',
            'run_id': m.run_id, 'run_dir': str(run.dir.resolve()), 'trial': m.trial.name,
            'mission': m.resolved.mission.get('name'), 'vehicle': m.resolved.vehicle.get('name'),
            'timing': m.timing.timing, 'fidelity': m.timing.fidelity, 'source': source,
            'bench': m.bench.name if m.bench else None}
    if source == 'hail':
        fb = s['feedback']
        if not len(fb):
            raise ConfigError(f'{run.dir}: no bridge pack feedback in the bag (a pure simulation? '
                              'export --source sim)')
        t, v, i_dis, temp = fb[:, 0] * 1e-9, fb[:, 1], fb[:, 2], fb[:, 3]
        # each reply held until the next one (at least one period), the last one period
        dt = np.maximum(np.diff(t, append=t[-1] + run.period_s), run.period_s)
        meta.update(test_object=_pack(m.sim_pack), measured_on=_pack(m.test_pack) if m.test_pack else None,
                    description='bridge/pack_feedback: the test pack read back each I/O period, scaled '
                                'to the simulated pack (voltage x sim series / test series, current x '
                                'sim parallel / test parallel); temperature the test pack\'s')
    elif source == 'logger':
        log = s['logger']
        log = log[log[:, 0] * 1e-9 <= run.sim_time_s]
        if len(log) < 2:
            raise ConfigError(f'{run.dir}: {len(log)} logger samples in the bag: too few to export')
        t, v, i_dis = log[:, 0] * 1e-9, log[:, 1], log[:, 2]
        temp = np.full(len(t), math.nan)   # the logger reads no temperature
        edges = np.concatenate(([0.0], (t[1:] + t[:-1]) / 2, [run.sim_time_s]))
        dt = np.clip(np.diff(np.clip(edges, 0.0, run.sim_time_s)), 0.0, None)
        meta.update(test_object=_pack(m.test_pack) if m.test_pack else None,
                    power_scale_to_sim_pack=m.test_scale,
                    description='bridge/logger: the independent 2 s logger on the test pack, unscaled; '
                                'each sample held from the midpoints to its neighbours')
    elif source == 'sim':
        sim = run.sim
        if sim is None:
            raise ConfigError(f'{run.dir}: the run has no sim time to simulate')
        t, v, i_dis, temp = sim['t'] - sim['period_s'], sim['v'], sim['i'], sim['temp_c']
        dt = np.full(len(t), sim['period_s'])
        meta.update(test_object=_pack(m.sim_pack),
                    description="the pure simulation of the trial on the plant's pack model (the "
                                "report's Sim), one row per I/O period, stamped at its start")
    else:
        raise ConfigError(f'unknown source {source!r} (one of {", ".join(SOURCES)})')
    i = -i_dis   # BDF: positive charges
    q = i * dt / 3600.0   # Ah moved in each row's interval
    e = v * i * dt / 3600.0
    cols = {TEST_TIME: t, VOLTAGE: v, CURRENT: i, CYCLE: np.ones(len(t), dtype=np.int64),
            STEP: np.ones(len(t), dtype=np.int64), TEMPERATURE: temp, POWER: v * i,
            CHARGING_CAPACITY: np.cumsum(np.clip(q, 0.0, None)),
            DISCHARGING_CAPACITY: np.cumsum(np.clip(-q, 0.0, None)), NET_CAPACITY: np.cumsum(q),
            CHARGING_ENERGY: np.cumsum(np.clip(e, 0.0, None)),
            DISCHARGING_ENERGY: np.cumsum(np.clip(-e, 0.0, None)), NET_ENERGY: np.cumsum(e)}
    meta['columns'] = list(cols)
    meta['rows'] = len(t)
    meta['cycle_step'] = 'one trial is one cycle of one step (a mission, not a cycling protocol)'
    return cols, meta


def write_csv(path: Path, cols: dict[str, np.ndarray]) -> None:
    """A BDF CSV: the header row of preferred labels, then one row per sample (NaN left empty)."""
    def cell(x):
        if isinstance(x, (int, np.integer)):
            return str(int(x))
        return '' if math.isnan(x) else repr(float(x))
    tmp = path.with_name(path.name + '.tmp')
    with open(tmp, 'w', newline='') as f:
        w = csv.writer(f)
        w.writerow(cols)
        for row in zip(*cols.values(), strict=True):
            w.writerow([cell(x) for x in row])
    tmp.replace(path)


def write_parquet(path: Path, cols: dict[str, np.ndarray], meta: dict) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq
    table = pa.table({k: pa.array(v) for k, v in cols.items()}).replace_schema_metadata(
        {'bdf': json.dumps(meta)})
    tmp = path.with_name(path.name + '.tmp')
    pq.write_table(table, tmp)
    tmp.replace(path)


def read_table(path: str | Path) -> dict[str, np.ndarray]:
    """A BDF CSV or Parquet file back as label -> float array (empty CSV cells NaN)."""
    if str(path).endswith('.parquet'):
        import pyarrow.parquet as pq
        return {k: np.asarray(v, dtype=float) for k, v in pq.read_table(path).to_pydict().items()}
    with open(path, newline='') as f:
        rows = list(csv.reader(f))
    head, body = rows[0], rows[1:]
    return {h: np.array([float(r[k]) if r[k] else math.nan for r in body]) for k, h in enumerate(head)}


def export_run(run_dir: str | Path, sources=None, out: str | Path | None = None,
               fmt: str = 'csv') -> list[Path]:
    """Write each source's BDF table (csv or parquet) and its metadata sidecar; returns the tables.
    No ``sources``: every one the run has (a pure run has no bench: sim only)."""
    if fmt not in ('csv', 'parquet'):
        raise ConfigError(f'unknown format {fmt!r} (csv or parquet)')
    run = RunData(run_dir)
    if not sources:
        has = {'hail': len(run.series['feedback']) > 0, 'logger': len(run.series['logger']) >= 2,
               'sim': run.sim_time_s > 0}
        sources = [k for k in SOURCES if has[k]]
    out = Path(out) if out else run.dir / 'bdf'
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for source in sources:
        cols, meta = source_table(run, source)
        stem = f'HAIL__{run.manifest.trial.name}__{run.manifest.run_id}__{source}.bdf'
        path = out / f'{stem}.{fmt}'
        if fmt == 'csv':
            write_csv(path, cols)
        else:
            write_parquet(path, cols, meta)
        (out / f'{stem}.metadata.json').write_text(json.dumps(meta, indent=2))
        written.append(path)
    return written


def main_export(args) -> int:
    try:
        paths = export_run(args.run_dir, args.source, args.out, args.format)
    except (ConfigError, FileNotFoundError) as e:
        print(f'hail export: {e}', file=sys.stderr)
        return 2
    for p in paths:
        print(p)
    return 0
