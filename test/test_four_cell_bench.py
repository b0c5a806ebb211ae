"""A bench whose test pack is not the seed's 5 cells: the run manifest carries the test pack to
every consumer (the emulator's pack, the bridge's scaling, the supervisor's per-cell limits, the
report's logger energy), so a 4-cell bench is as right as the 5-cell one."""

from __future__ import annotations

import json
import sys

import pytest
import yaml
from harness import wait_until
from test_trial import _emulator_control, children_gone, sim_started

from hail_msgs_py.configio import read_yaml, resolve_config
from hail_msgs_py.manifest import load_manifest
from hail_supervisor.limits import LimitMonitor, LimitsConfig
from hail_msgs_py import records as r

TRIAL = 'uuv_lwv_3kt_demo'


def four_cell_bench(tmp_path, fault_high_v=16.8):
    """The emulated bench with 4 CGR18650A cells: every voltage of the bench file scaled to 4
    cells (3.0-4.2 V a cell), the supply's CV at 4.2 V a cell."""
    b = read_yaml(resolve_config('emulated', 'benches'))
    b.update(name='emulated_4cell', test_series=4)
    b['load']['undervoltage_v'] = 12.0
    b['supply'].update(voltage_v=16.8, ovp_v=17.6)
    b['limits'].update(fault_low_v=12.0, warn_low_v=12.4, warn_high_v=16.64, fault_high_v=fault_high_v)
    path = tmp_path / 'emulated_4cell.yaml'
    path.write_text(yaml.safe_dump(b))
    return path


def hail_trial(node_process, out, bench, duration='20'):
    return node_process([sys.executable, '-m', 'hail_supervisor.cli', 'trial', TRIAL, '--out', str(out),
                         '--fidelity', 'averaged', '--no-progress', '--bench', str(bench),
                         '--duration', duration], name='hail-trial')


def test_supervisor_limits_count_the_test_packs_cells():
    """16.9 V is 4.225 V a cell on 4 cells (over 4.2 V) but 3.38 V on 5: the divisor matters."""
    state = r.PackState(stamp_ns=0, source='test_pack', voltage_v=16.9, current_a=1.0, soc=float('nan'),
                        temperature_c=25.0)
    four, five = LimitMonitor(LimitsConfig(), test_series=4), LimitMonitor(LimitsConfig(), test_series=5)
    ev4 = [e for k in range(3) for e in four.on_test_pack(state, float(k))]
    ev5 = [e for k in range(3) for e in five.on_test_pack(state, float(k))]
    assert [e.kind for e in ev4] == ['cell_voltage'] and 'cell voltage 4.225 V above 4.2 V' in ev4[0].message
    assert ev5 == []
    none = LimitMonitor(LimitsConfig(), test_series=0)  # no test pack: a named fault, not a crash
    assert 'no test pack' in none.on_test_pack(state, 0.0)[0].message


def test_four_cell_bench_trial_is_as_right_as_the_five_cell_one(node_process, tmp_path):
    energy = {}
    for cells, bench in ((5, 'emulated'), (4, four_cell_bench(tmp_path))):
        out = tmp_path / f'run{cells}'
        proc = hail_trial(node_process, out, bench)
        assert proc.wait_exit(240) == 0, proc.output_tail()
        run, gone = children_gone(out)
        assert gone and run['outcome'] == 'complete', run['reason']
        m = load_manifest(out)
        assert (m.test_pack.series, m.test_pack.parallel, m.sim_pack.cells) == (cells, 1, 777)
        assert m.test_scale == pytest.approx(777 / cells)
        start = [e for e in run['events'] if e[1] == 'supervisor.start']
        assert start, run['events']
        energy[cells] = json.loads((out / 'report' / 'report.json').read_text())['energy']
    e4, e5 = energy[4], energy[5]
    # measured here on a quiet machine: HAIL vs Sim 0.0001 % on both; logger vs Sim 0.9445 % (5
    # cells), 0.9449 % (4), the 2 s logger's sampling of a 20 s acceleration. Under load the
    # logger's samples move (its time base, issue 15): 0.7 % apart once in CI. A 5-cell divisor on
    # 4 cells would read 25 % high in the logger energy and 20 % low in the cell voltages
    assert e4['err_HAIL_vs_Sim_pct'] < 0.1 and e5['err_HAIL_vs_Sim_pct'] < 0.1
    assert e4['E_Sim_Wh'] == e5['E_Sim_Wh']
    assert e4['E_logger_Wh'] == pytest.approx(e5['E_logger_Wh'], rel=0.02)
    assert abs(e4['err_logger_vs_Sim_pct'] - e5['err_logger_vs_Sim_pct']) < 2.0, (e4, e5)


def test_four_cell_supervisor_trips_on_a_cell_over_its_limit(node_process, tmp_path):
    """+2 V on the 4-cell pack: above the supply's 16.8 V the supply stops sourcing, the pack carries
    the load's 3 A of the supply's share and reads about 17.06 V, 4.27 V a cell, until the bridge's
    next supply sample (every 0.5 s of sim time) takes that share off the load: then about 18.07 V,
    4.52 V a cell. The supervisor's per-cell limit fires on either (the fault's wall-clock
    injection decides which; the bench's own limit is set above them here, 17.2 V, so only the
    supervisor can see it; over 5 cells the same voltages would be 3.41 and 3.61 V a cell)."""
    out = tmp_path / 'run'
    proc = hail_trial(node_process, out, four_cell_bench(tmp_path, fault_high_v=17.2), duration='60')
    wait_until(lambda: sim_started(out), 120, 'the sim to start')
    _emulator_control(out, 'EMUL:FAULT:OVOLT 2.0')
    assert proc.wait_exit(240) == 3, proc.output_tail()
    run, gone = children_gone(out)
    assert gone and run['outcome'] == 'failed'
    cell = [e for e in run['events'] if e[1] == 'limit.cell_voltage']
    assert cell and 'above 4.2 V' in cell[0][2], run['events']
    assert 4.24 < float(cell[0][2].split('cell voltage ')[1].split(' V')[0]) < 4.55, cell
