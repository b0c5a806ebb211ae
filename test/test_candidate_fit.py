"""Issue 18's short end to end (lockstep, the emulated bench): a hidden cell that is not the
CGR18650A (config/packs/nmc3ah_synthetic.yaml, a synthetic 3 Ah NMC-like set) on the bench, a short
characterization protocol through the bridge, supervisor and recorder, `hail fit` on its bag, and
the fitted cell against the hidden one on a current profile the fit never saw, both run by the
sim's cell kernel. Then point 6: a trial whose sim cell is not the bench's test cell is refused
unless it says `test_cell:`."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import yaml

from hail_msgs_py.configio import ConfigError, read_yaml, resolve_config
from hail_sim.battery import load_cell_parameters
from hail_supervisor.fit import FitData, capacity_steps, fit_cell, held_out_error, simulate_cell

HIDDEN = 'nmc3ah_synthetic'
# three SOC steps down at 1C, each with a 10 s 1C pulse and rests, then a charge at the bench's
# 1.4 A: SOC 0.85 -> 0.44 -> 0.52, 3390 s of sim time. No CV hold: its taper in fast lockstep
# outruns the supervisor's logger cross-check (fit.py's docstring), so SOC counts from the
# emulator's start (hail-bench --soc, 0.85).
SHORT_PROTOCOL = ('[Discharge at 1C for 10 s; Rest for 120 s; Discharge at 1C for 480 s; '
                  'Rest for 240 s] * 3; Charge at 1.4 A for 600 s; Rest for 240 s')
EMULATOR_SOC0 = 0.85


def held_out_profile(seed: int = 7) -> np.ndarray:
    """A pulse train the fit never saw: 2400 s of 1 s samples, each 5-60 s segment a random
    current between -1.4 A (charge) and 3 A; about 0.2 of SOC down on average."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < 2400:
        out += [float(rng.uniform(-1.4, 3.0))] * int(rng.integers(5, 60))
    return np.array(out[:2400])


@pytest.fixture(scope='module')
def nmc_bench(tmp_path_factory):
    d = read_yaml(resolve_config('emulated', 'benches'))
    d.update(name='emulated_nmc3ah', test_cell=HIDDEN)
    path = tmp_path_factory.mktemp('bench') / 'emulated_nmc3ah.yaml'
    path.write_text(yaml.safe_dump(d))
    return path


def test_characterize_fit_and_held_out_error(node_process, tmp_path, nmc_bench):
    run = tmp_path / 'run'
    proc = node_process([sys.executable, '-m', 'hail_supervisor.cli', 'protocol', str(nmc_bench),
                         SHORT_PROTOCOL, '--out', str(run), '--no-progress'], name='hail-protocol')
    assert proc.wait_exit(240) == 0, proc.output_tail()
    fitted = tmp_path / 'nmc3ah_fit.yaml'
    p = subprocess.run([sys.executable, '-m', 'hail_supervisor.cli', 'fit', str(run), '--soc0',
                        str(EMULATOR_SOC0), '--capacity-ah', '3.0', '--name', 'nmc3ah_fit', '--out',
                        str(fitted)], capture_output=True, text=True, timeout=240)
    assert p.returncode == 0, p.stdout + p.stderr
    assert fitted.with_suffix('.png').stat().st_size > 10_000
    header = fitted.read_text().split('kind: cell')[0]
    assert 'RMS mV' in header and 'discharge pulse' in header and '+-' in header
    cell = load_cell_parameters(fitted)            # the sim's own loader accepts it
    hidden = load_cell_parameters(HIDDEN)
    # the fit's own residual (the ideal emulator: the bench's DAQ quantisation only)
    rms_fit = float(header.split('#   all')[1].split()[1])
    assert rms_fit < 1.0, header
    # R_s and the OCV inside the record's SOC range against the hidden truth
    for s in (0.5, 0.7, 0.85):
        assert cell.ocv(s) == pytest.approx(hidden.ocv(s), abs=2e-3)
    r_s = [c.functions['r_s'][2] + c.functions['r_s'][3] * 0.6 + c.functions['r_s'][0] * np.exp(
        c.functions['r_s'][1] * 0.6) for c in (cell, hidden)]
    assert r_s[0] == pytest.approx(r_s[1], rel=0.05)
    # held out: from rest at SOC 0.85 (hidden), the fitted cell at the same rested voltage
    v_true, v_fit = held_out_error(hidden, cell, held_out_profile(), 1.0, 0.85)
    err = (v_fit - v_true) * 1e3
    rms, mx = float(np.sqrt(np.mean(err ** 2))), float(np.abs(err).max())
    print(f'held-out pulse train: RMS {rms:.3f} mV, max {mx:.3f} mV')
    assert rms < 10.0 and mx < 30.0


def _trial(tmp_path, **keys):
    t = read_yaml(resolve_config('uuv_lwv_3kt_hail_demo', 'trials'))
    t.pop('output', None)
    t.update(keys)
    path = tmp_path / 'trial.yaml'
    path.write_text(yaml.safe_dump(t))
    return path


def test_a_sim_cell_other_than_the_test_cell_needs_the_trials_word(tmp_path):
    from hail_supervisor.resolve import resolve_run
    with pytest.raises(ConfigError) as e:
        resolve_run(_trial(tmp_path, cell='cgr18650a_testpack'), bench='emulated')
    assert ("the sim pack's cell is cgr18650a_testpack (the trial key cell) but bench emulated's test "
            "pack is cgr18650a (its test_cell)") in str(e.value)
    assert "set 'test_cell: cgr18650a' in the trial" in str(e.value)
    m = resolve_run(_trial(tmp_path, cell='cgr18650a_testpack', test_cell='cgr18650a'), bench='emulated')
    assert (m.sim_pack.cell, m.test_pack.cell) == ('cgr18650a_testpack', 'cgr18650a')
    with pytest.raises(ConfigError, match="test_cell is chen2006 but bench emulated's test pack is "
                       'cgr18650a'):
        resolve_run(_trial(tmp_path, cell='cgr18650a_testpack', test_cell='chen2006'), bench='emulated')
    # no bench, no test cell: nothing to say
    assert resolve_run(_trial(tmp_path, cell='cgr18650a_testpack'), bench='none').sim_pack.cell == \
        'cgr18650a_testpack'


def test_a_start_at_the_test_packs_voltage_needs_a_test_pack(tmp_path):
    """initial_soc_from: test_pack_ocv reads the bench's pack: a pure run is refused, naming it;
    an unknown source is refused by the trial's own validation."""
    from hail_supervisor.resolve import resolve_run
    m = resolve_run(_trial(tmp_path, initial_soc_from='test_pack_ocv'), bench='emulated')
    assert json.loads(m.model_dump_json())['resolved']['trial']['initial_soc_from'] == 'test_pack_ocv'
    with pytest.raises(ConfigError, match='initial_soc_from: test_pack_ocv needs a test pack'):
        resolve_run(_trial(tmp_path, initial_soc_from='test_pack_ocv'), bench='none')
    with pytest.raises(ConfigError, match='initial_soc_from'):
        resolve_run(_trial(tmp_path, initial_soc_from='logger'), bench='emulated')


def test_the_capacity_of_hail_characterize_is_its_discharge_after_the_first_hold():
    """`hail characterize`: CC-CV, rest, the C/3 discharge to 3 V, rest, the charge back and a
    second hold, then the pulses (some also ending at 3 V). The capacity is the first discharge
    to 3 V after a full cell, from the hold just before it; SOC is anchored at the last hold."""
    def st(k, text, start, end, ended):
        return {'step': k, 'text': text, 'start_s': start, 'end_s': end, 'ended': ended}
    done = [st(1, 'Charge at 1.4 A until 4.2 V', 0, 849, '4.2000 V (read 4.1997 V) >= 4.2 V'),
            st(2, 'Hold at 4.2 V until C/50', 849, 1916, '|-0.0596| A <= 0.06 A'),
            st(3, 'Rest for 300 s', 1916, 2216, '300 s'),
            st(4, 'Discharge at C/3 until 3 V', 2216, 12699, '3.0000 V (read 3.0013 V) <= 3 V'),
            st(6, 'Charge at C/3 until 4.2 V', 12999, 23324, '4.2000 V (read 4.1997 V) >= 4.2 V'),
            st(7, 'Hold at 4.2 V until C/50', 23324, 24263, '|-0.0599| A <= 0.06 A'),
            st(9, 'Discharge at 1C for 10 s', 24563, 24573, '10 s'),
            st(23, 'Discharge at C/2 for 1440 s or until 3 V', 31023, 32100,
               '3.0000 V (read 3.0011 V) <= 3 V')]
    holds = [done[1], done[5]]
    hold, dis = capacity_steps(done, holds, 3.0)
    assert (hold['step'], dis['step']) == (2, 4)
    assert capacity_steps(done, holds[1:], 3.0)[1]['step'] == 23   # a run that starts at its second hold
    assert capacity_steps(done[:4], [], 3.0) is None                # no full cell: --capacity-ah
    assert capacity_steps(done[:3], holds[:1], 3.0) is None         # never discharged to 3 V


def _record_to_empty(cell):
    """The hidden cell's voltage (the sim's own kernel, 1 s readings) from rest at SOC 0.95 over
    six [10 s 1C pulse; 120 s rest; 1C for 540 s; 300 s rest] down to SOC 0.03: the range a
    characterization's capacity discharge covers, with pulses at every step."""
    from hail_sim.battery import X_SIZE, X_SOC, X_TEMP
    i, kind = [], []
    for _ in range(6):
        for amps, secs, k in ((3.0, 10, 'discharge pulse'), (0.0, 120, 'rest'), (3.0, 540, 'discharge'),
                              (0.0, 300, 'rest')):
            i += [amps] * secs
            kind += [k] * secs
    i, dt = np.array(i), np.ones(len(i))
    x = np.zeros(X_SIZE)
    x[X_SOC], x[X_TEMP] = 0.95, 25.0
    v = simulate_cell(cell.to_array(), x, i, dt, 25.0)
    soc = 0.95 - np.concatenate(([0.0], np.cumsum(i * dt)[:-1])) / cell.capacity_c
    return FitData(np.cumsum(dt) - 1.0, v, i, dt, soc, 25.0, cell.capacity_c, [], np.array(kind),
                   'given', 'given')


def test_a_record_to_empty_fits_the_resistance_knee():
    """The resistances rise steeply near empty: with a straight R(SOC) a record that reaches
    there tilted the line (11.8 mV RMS on hail characterize's mid-SOC pulses); each R now has a
    knee (a exp(-20 s)) when the record goes below SOC 0.2."""
    hidden = load_cell_parameters(HIDDEN)
    data = _record_to_empty(hidden)
    res = fit_cell(data, 'knee_fit', hidden)
    assert {'r_s.a', 'r_ts.a', 'r_tl.a'} <= set(res.layout.names)
    rows = {k: rms for k, _, rms, _ in res.residual_table()}
    print('residual RMS mV:', {k: round(v, 3) for k, v in rows.items()})
    assert rows['discharge pulse'] < 1.0 and rows['all'] < 1.0  # a straight R: 4.7 and 2.7 mV
    f = res.cell.functions

    def r_s(fn, s):
        return fn[0] * np.exp(fn[1] * s) + fn[2] + fn[3] * s
    for s in (0.1, 0.3, 0.6, 0.9):  # the hidden set's knee has the fit's exponent (-20)
        assert r_s(f['r_s'], s) == pytest.approx(r_s(hidden.functions['r_s'], s), rel=0.05), s
