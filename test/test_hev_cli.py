"""hail-sim run on an HEV trial: summary (consumption, trace miss, charge), series and plots."""

import json

import numpy as np
import pytest

from hail_sim import cli
from hail_sim import hev_kernel as K


def test_hev_run_writes_outputs(tmp_path, capsys):
    out = tmp_path / 'run'
    rc = cli.main(['run', 'hev_udds', '--fidelity', 'averaged', '--out', str(out), '--no-progress'])
    assert rc == 0
    text = capsys.readouterr().out
    assert 'Wh/km' in text and 'trace miss' in text and 'C per string' in text
    ts = np.load(out / 'timeseries.npz')
    assert set(ts.files) == set(K.OUT_COLUMNS)
    assert len(ts['t']) == pytest.approx(1369, abs=1)  # 1 s decimation
    assert set(np.unique(np.round(ts['gear']))) >= {1.0, 2.0, 3.0}
    s = json.loads((out / 'summary.json').read_text())
    assert s['fidelity'] == 'averaged' and s['stop_reason'] == 'duration' and s['error'] is None
    assert s['cycle'] == 'udds' and s['run_length_s'] == pytest.approx(1369.0, abs=0.01)
    assert s['net_charge_c'] == pytest.approx(11493, rel=0.2)
    assert s['charge_per_string_c'] == pytest.approx(s['net_charge_c'] / 23)
    assert s['trace_miss_kmh_rms'] < 2.0
    assert 90 < s['energy_wh_per_km'] < 140
    assert s['distance_km'] == pytest.approx(s['schedule_distance_km'], rel=0.005)
    assert s['energy_wh_per_km'] * s['distance_km'] == pytest.approx(s['energy_wh'], rel=1e-9)
    assert s['regen_wh'] > 0 and s['shifts'] > 20
    for name in ('speed', 'torque', 'motor_speed', 'gear', 'current', 'voltage', 'soc'):
        assert (out / f'{name}.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_hev_switching_short_run(tmp_path, capsys):
    # compile (or load) the kernel first: the timing bound below is for stepping, not compiling
    assert cli.main(['run', 'hev_ftp75', '--out', str(tmp_path / 'warm'), '--duration', '0.01',
                     '--no-progress', '--no-plots']) == 0
    out = tmp_path / 'sw'
    rc = cli.main(['run', 'hev_ftp75', '--out', str(out), '--duration', '30', '--no-progress', '--no-plots'])
    assert rc == 0
    s = json.loads((out / 'summary.json').read_text())
    assert s['fidelity'] == 'switching' and s['step_s'] == pytest.approx(10e-6)
    assert s['steps'] == 3_000_000
    assert s['ns_per_step'] < 1000.0  # 10x regression bound (about 80-100 ns per 10 us step)
    assert s['cycle'] == 'ftp75' and s['distance_km'] > 0.05
