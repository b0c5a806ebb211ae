"""`hail protocol` end to end on the emulated bench (lockstep): the protocol node in the sim's place,
the real emulator, bridge, supervisor and recorder. The truth is the emulator's own state
(bench_state.json: the pack's SOC, the load and supply) and the bag, never the protocol's belief.

In lockstep the emulator integrates each demand's current until the next demand's stamp moves its
clock, so its pack has every period but the last (the bridge goes to its safe state after it):
the bag's charge less the last period's is what the emulator's SOC says moved."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

import yaml

from hail_msgs_py.configio import read_yaml, resolve_config
from hail_msgs_py.manifest import load_manifest
from hail_supervisor.bag import read_bag
from hail_supervisor.report import load_bag_series

CAPACITY_AH = 7232.36 / 3600.0     # cgr18650a, a cell (the emulated bench's 5s1p)
EMULATOR_SOC0 = 0.85               # hail-bench --soc default: where the emulated pack starts


def hail_protocol(node_process, out, steps, *extra):
    return node_process([sys.executable, '-m', 'hail_supervisor.cli', 'protocol', 'emulated', steps,
                         '--out', str(out), '--no-progress', *extra], name='hail-protocol')


def emulator_pack(out):
    return json.loads((out / 'bench_state.json').read_text())


def test_discharge_rest_charge_to_a_voltage_and_hold(node_process, tmp_path):
    out = tmp_path / 'run'
    proc = hail_protocol(node_process, out, 'Discharge at 1C for 120 s; Rest for 60 s; '
                         'Charge at 1.4 A until 4.2 V; Hold at 4.2 V for 30 s')
    assert proc.wait_exit(300) == 0, proc.output_tail()
    run = json.loads((out / 'run.json').read_text())
    assert run['outcome'] == 'complete' and 'protocol complete: 4 steps' in run['reason'], run['reason']
    steps = run['sim']['protocol']
    assert [s['ended'].split()[-1] for s in steps] == ['s', 's', 'margin)', 's']
    assert steps[2]['ended'].endswith('>= 4.195 V (the rated 4.2 V less the 5 mV margin)')
    # the bag: demands at the steps' currents, every one answered, the raw pack voltage inside
    # the cell's 3.0-4.2 V though the reading the protocol ends on lags 7 periods
    m = load_manifest(out)
    s = load_bag_series(out / 'bag', m.ros.namespace, m.run_id)
    T = m.timing.io_period_s
    assert T == 0.2  # the default
    assert s['unanswered'] == 0 and s['answered'] == len(s['t']) == round(steps[-1]['end_s'] / T)
    i, t = s['i_demand'], s['t']
    assert np.all(i[t < 120 - 1e-6] == pytest.approx(CAPACITY_AH, abs=1e-6))
    assert np.all(i[(t > 120 - 1e-6) & (t < 180 - 1e-6)] == 0.0)
    charging = i[(t > 180 - 1e-6) & (t < steps[2]['end_s'] - 1e-6)]
    assert len(charging) > 10 and np.all(charging == pytest.approx(-1.4, abs=1e-6))  # the supply's share
    raw = s['test_pack'][:, 1] / 5
    assert 3.5 < raw.min() and raw.max() <= 4.2
    # the supply charged the pack: the emulator's own SOC, against the bag (less the last period)
    bag_c = float(np.sum(s['i_measured']) * T)
    emu = emulator_pack(out)
    moved_c = (EMULATOR_SOC0 - emu['pack']['soc']) * CAPACITY_AH * 3600.0
    assert moved_c == pytest.approx(bag_c - s['i_measured'][-1] * T, abs=0.02)  # 20 mC of some 300 C
    assert sum(st['charge_c'] for st in steps) == pytest.approx(bag_c, abs=1e-6)
    assert steps[0]['charge_ah'] == pytest.approx(CAPACITY_AH * 120 / 3600, rel=1e-3)
    assert steps[2]['charge_ah'] < -0.01
    # the end: load off at 0 A, supply off (the emulator's last word)
    assert not emu['load']['input_on'] and emu['load']['current_a'] == 0.0 and not emu['supply']['output_on']
    assert (out / 'report' / 'protocol.md').exists()


def test_a_protocol_past_the_cells_maximum_is_stopped_by_the_limits(node_process, tmp_path):
    """A protocol obeys every limit of a trial: 1.4 A of charge for 2 h from SOC 0.85 would take
    the cell past 4.2 V; the supervisor (4.2 V a cell for 3 samples) or the bridge (21 V for its
    samples) stops it. (A charge: it reaches its limit in about a third of the sim time a 1C
    discharge needs to reach 3.0 V, and a test of each direction's limit is in test_trial.py.)"""
    out = tmp_path / 'run'
    proc = hail_protocol(node_process, out, 'Charge at 1.4 A for 2 hours')
    assert proc.wait_exit(400) == 3, proc.output_tail()
    run = json.loads((out / 'run.json').read_text())
    assert run['outcome'] == 'failed'
    names = [e[1] for e in run['events']]
    # (in lockstep the bridge's own trip usually comes first: it judges every period as it
    # answers, the supervisor its readings as they arrive)
    assert 'limit.cell_voltage' in names or 'above the 21 V limit' in run['reason'], run['reason']
    emu = emulator_pack(out)
    assert not emu['load']['input_on'] and emu['load']['current_a'] == 0.0
    assert not emu['supply']['output_on']
    # stopped at the limit, not long after: the pack's own voltage at rest is under 4.2 V a cell
    assert emu['pack']['v_term'] / 5 < 4.2
    assert 0.85 < emu['pack']['soc'] < 1.0
    assert run['sim']['protocol'][0]['end_s'] != run['sim']['protocol'][0]['end_s']  # NaN: never ended


def test_a_charge_the_bench_cannot_source_is_refused_before_anything_starts(node_process, tmp_path):
    out = tmp_path / 'run'
    proc = hail_protocol(node_process, out, 'Rest for 1 s\nCharge at 2 A until 4.2 V')
    assert proc.wait_exit(60) == 2
    assert ("step 2 'Charge at 2 A until 4.2 V': 2 A a cell (2 A for the pack); bench emulated can "
            "source 1.4 A (1.4 A a cell)") in proc.output_tail()
    assert not out.exists()



def bridge_supply_currents(bag) -> list[float]:
    """The supply currents the bridge measured, from its diagnostics in the bag."""
    out = []
    for topic, _, _, msg in read_bag(bag):
        if topic == '/diagnostics':
            for st in msg.status:
                vals = {kv.key: kv.value for kv in st.values}
                if 'supply_current_a' in vals:
                    out.append(float(vals['supply_current_a']))
    return out


@pytest.mark.timeout(600)
def test_cc_cv_charge_to_full_and_a_rest_carry_what_was_asked(node_process, tmp_path):
    """CC-CV charge to full (#18: `hail characterize`'s first steps; the hold 2200 s on the pack
    model, test_protocol_grammar.closed_loop, to SOC 0.993) of the 3 Ah NMC-like cell, whose OCV
    above SOC 0.983 is above 4.17 V. There the emulated supply (21.0 V) droops in CV and gives
    less than its 3 A. The bridge measures it and offsets the load by what it really gives, and
    reports the pack current as the load's command minus it (the analog 6060B has no current
    readback): the independent logger agrees (no logger_mismatch, which stopped `hail
    characterize` before), the hold ends on the current the pack really carried, the rest after
    it is a rest (it discharged 0.27 A while the load was offset by the 3 A setting), and the
    bag's charge is what the emulator's own SOC says moved."""
    d = read_yaml(resolve_config('emulated', 'benches'))
    d.update(name='emulated_nmc3ah', test_cell='nmc3ah_synthetic')
    bench = tmp_path / 'emulated_nmc3ah.yaml'
    bench.write_text(yaml.safe_dump(d))
    out = tmp_path / 'run'
    proc = node_process([sys.executable, '-m', 'hail_supervisor.cli', 'protocol', str(bench),
                         'Charge at 1.4 A until 4.2 V; Hold at 4.2 V until C/50; Rest for 60 s',
                         '--out', str(out), '--no-progress'], name='hail-protocol')
    assert proc.wait_exit(560) == 0, proc.output_tail()
    run = json.loads((out / 'run.json').read_text())
    assert run['outcome'] == 'complete', run['reason']
    cc, cv, rest = run['sim']['protocol']
    assert cc['ended'].endswith('>= 4.195 V (the rated 4.2 V less the 5 mV margin)'), cc
    assert cv['ended'].endswith('<= 0.06 A'), cv
    assert abs(rest['charge_c']) < 0.5, rest            # 0.27 A x 60 s = 16 C before
    supply = bridge_supply_currents(out / 'bag')
    assert max(supply) == pytest.approx(3.0, abs=1e-6) and min(supply) < 2.0, (min(supply), max(supply))
    m = load_manifest(out)
    s = load_bag_series(out / 'bag', m.ros.namespace, m.run_id)
    T = m.timing.io_period_s
    i_meas = s['i_measured']
    bag_c = float(np.sum(i_meas) * T)
    emu = emulator_pack(out)
    moved_c = (EMULATOR_SOC0 - emu['pack']['soc']) * 3.0 * 3600.0
    assert moved_c == pytest.approx(bag_c - i_meas[-1] * T, abs=0.5), (moved_c, bag_c)  # of some 1700 C
    assert emu['pack']['soc'] > 0.99
