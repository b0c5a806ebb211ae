"""Bench protocols (hail_sim.protocol, hail_supervisor.protocols): the PyBaMM-style grammar, good
and bad strings and their errors, what a bench cannot do, and the schedule run in closed loop on
the pack model the bench emulator simulates its test pack with (hail_sim.battery.PackModel), the
bench's lockstep exchange in plain Python: the period's demand held over the period, the reply the
pack's voltage under it."""

from __future__ import annotations

import math

import pytest

from hail_hw_bridge.config import bench_from_dict, load_bench
from hail_hw_bridge.core.filters import RunningMedian
from hail_msgs_py.configio import read_yaml, resolve_config
from hail_sim.battery import PackModel, load_cell_parameters
from hail_sim.protocol import (BenchRange, ProtocolError, ProtocolRun, cell_pack, parse_protocol)
from hail_supervisor.protocols import bench_range, plan_protocol


def kinds(text):
    return [(s.kind, s.value and (s.value.value, s.value.unit), s.duration_s,
             tuple((u.value, u.unit) for u in s.until)) for s in parse_protocol(text)]


def test_the_pybamm_examples_parse():
    assert kinds('Discharge at 1C until 3.0 V\nRest for 1 hour; Charge at C/2 until 4.2 V, '
                 'Hold at 4.2 V until C/50\nDischarge at 2 A for 10 s') == [
        ('discharge', (1.0, 'C'), None, ((3.0, 'V'),)),
        ('rest', None, 3600.0, ()),
        ('charge', (0.5, 'C'), None, ((4.2, 'V'),)),
        ('hold', (4.2, 'V'), None, ((0.02, 'C'),)),
        ('discharge', (2.0, 'A'), 10.0, ())]
    # PyBaMM's own docstring examples that are bench steps (units glued or spaced, mA, mW, or)
    assert kinds('Charge at 200mA for 45 minutes; Discharge at 1 W for 0.5 hours; '
                 'Hold at 4.1 V until 50 mA; Discharge at C/20 for 0.5 hours or until 3.3V') == [
        ('charge', (0.2, 'A'), 2700.0, ()), ('discharge', (1.0, 'W'), 1800.0, ()),
        ('hold', (4.1, 'V'), None, ((0.05, 'A'),)), ('discharge', (0.05, 'C'), 1800.0, ((3.3, 'V'),))]


def test_repeats_expand_in_order():
    py = kinds('["Discharge at 2 A for 10 s", "Rest for 10 s"] * 3')  # a pasted Python list
    assert py == [('discharge', (2.0, 'A'), 10.0, ()), ('rest', None, 10.0, ())] * 3
    line = kinds('Repeat 2 times: Discharge at 1C for 6 minutes; Rest for 30 minutes\nRest for 1 h')
    assert line == [('discharge', (1.0, 'C'), 360.0, ()), ('rest', None, 1800.0, ())] * 2 + [
        ('rest', None, 3600.0, ())]
    nested = parse_protocol('[Rest for 1 s; (Discharge at 1 A for 1 s) * 2] * 2')
    assert [s.index for s in nested] == [1, 2, 3, 4, 5, 6]
    assert [s.kind for s in nested] == ['rest', 'discharge', 'discharge'] * 2


@pytest.mark.parametrize('text, message', [
    ('Discharge at 1C',
     "step 1 'Discharge at 1C': it would never end: add \"for <time>\" or \"until <voltage>\""),
    ('Rest for 1 s\nHold at 4.2 A until C/50',
     "step 2 'Hold at 4.2 A until C/50': '4.2 A' is a current (A, mA); expected a voltage (V, mV)"),
    ('Discharge at 1C until 0.1 A', "'0.1 A' is a current (A, mA); expected a voltage (V, mV)"),
    ('Rest at 1C for 1 h', 'a rest has no "at"'),
    ('Rest until 3 V', 'a rest ends after a time only'),
    ('Dance at 1C for 1 s', "step 1 'Dance at 1C for 1 s': not a step"),
    ('Discharge at 1 C for 3 fortnights', "'3 fortnights' is not a time"),
    ('Discharge at 0 A for 1 s', "'0 A' must be positive"),
    ('Charge at 200mA for 45 minutes (1 minute period)', 'recording periods are not bench settings'),
    ('Run US06 (A)', 'drive cycles ("Run ...") are trials on the bench: use hail trial'),
    ('[Rest for 1 s', "unbalanced '['"),
    ('[Rest for 1 s] * 0', 'a repeat of 0 times'),
    ('Repeat twice: Rest for 1 s', 'write "Repeat N times: step; step"'),
    ('  \n ', 'the protocol has no steps'),
])
def test_bad_strings_name_the_step_and_the_problem(text, message):
    with pytest.raises(ProtocolError) as e:
        parse_protocol(text)
    assert message in str(e.value)


def test_what_the_emulated_bench_can_do():
    b = load_bench(resolve_config('emulated', 'benches'))
    r = bench_range(b)
    # the bridge's clamp (-1.4 A a cell x 1 string) within the supply's 3 A CC limit; the load 3 A
    assert (r.sink_a, r.source_a) == (3.0, 1.4)
    steps, pack, _ = plan_protocol('emulated', 'Discharge at 1C until 3.0 V; Charge at C/2 until 4.2 V')
    assert pack.capacity_ah == pytest.approx(2.009, abs=1e-3) and len(steps) == 2
    with pytest.raises(ProtocolError) as e:
        plan_protocol('emulated',
                      'Charge at 1C until 4.2 V; Discharge at 4 A for 1 s; Hold at 4.3 V until C/50')
    msg = str(e.value)
    assert 'bench emulated (test pack 5s1p cgr18650a, sinks 3 A, sources 1.4 A) cannot run it' in msg
    assert ("step 1 'Charge at 1C until 4.2 V': 2.009 A a cell (2.009 A for the pack); "
            "bench emulated can source 1.4 A") in msg
    assert ("step 2 'Discharge at 4 A for 1 s': 4 A a cell (4 A for the pack); "
            "bench emulated can sink 3 A") in msg
    assert "step 3 'Hold at 4.3 V until C/50': 4.3 V is outside cell cgr18650a's rated 3-4.2 V" in msg


def test_a_bench_without_a_supply_refuses_charging():
    data = read_yaml(resolve_config('emulated', 'benches'))
    data.pop('supply')
    data['command']['min_cell_current_a'] = 0.0
    b = bench_from_dict(data)
    assert bench_range(b).source_a == 0.0
    plan_protocol(b, 'Discharge at 1C until 3.0 V; Rest for 10 s')  # the load alone can
    with pytest.raises(ProtocolError) as e:
        plan_protocol(b, 'Discharge at 1C until 3.0 V; Charge at C/2 until 4.2 V')
    assert ("step 2 'Charge at C/2 until 4.2 V': charging needs the supply: bench emulated can source 0 A "
            "(it has no supply section)") in str(e.value)


def closed_loop(cell, text, soc, bench=BenchRange('emulated', 3.0, 1.4), series=5, parallel=1, period_s=1.0,
                r_scale=1.0, window=15):
    """The protocol on the pack model, period by period as the lockstep bench runs it: the
    bridge's running median (the emulated bench's median_window 15) on the voltage it replies."""
    c = load_cell_parameters(cell)
    pack = cell_pack(c, series, parallel, period_s)
    if r_scale != 1.0:  # the controller told a smaller resistance than the pack has
        pack = type(pack)(**{**pack.__dict__, 'r_min_ohm': pack.r_min_ohm / r_scale})
    run = ProtocolRun(parse_protocol(text), pack, bench, period_s, lag_periods=(window - 1) // 2)
    model, median = PackModel(c, series, parallel, soc=soc), RunningMedian(window)
    q0, trace = model.charge_out_c, []
    i = run.start()
    while i is not None:
        model.advance(i, period_s)
        v = model.terminal_voltage(i)
        v_read = median.update(v)
        trace.append((run.k, i, v / series, v_read / series))
        i = run.on_period(v_read, i)
    return run, model, model.charge_out_c - q0, trace


def test_capacity_and_cccv_on_the_pack_model_stay_inside_the_cell_limits():
    run, model, moved, trace = closed_loop(
        'cgr18650a', 'Discharge at 1C until 3.0 V; Rest for 60 s; Charge at C/2 until 4.2 V; '
        'Hold at 4.2 V until C/50', soc=0.85)
    s = run.summary()
    ends = [r['ended'] for r in s]
    assert ends[0].endswith('<= 3 V') and ends[1] == '60 s' and ends[3].endswith('<= 0.04018 A'), ends
    assert ends[2].endswith('>= 4.195 V (the rated 4.2 V less the 5 mV margin)'), ends
    # the charge the steps counted is the charge the pack moved
    assert sum(r['charge_c'] for r in s) == pytest.approx(moved, rel=1e-9)
    # the raw voltage (what the supervisor and the bridge's limits judge) never crosses the cell's
    # 3.0-4.2 V although the reading lags 7 periods: the extrapolated end and the margin of the
    # charge's end and the hold (4.19999 V a cell with the charge ended at the rating)
    raw = [t[2] for t in trace]
    assert 3.0 < min(raw) < 3.006 and 4.195 < max(raw) < 4.1985
    cc = [t for t in trace if t[0] == 0]
    assert all(t[1] == pytest.approx(2.009, abs=1e-3) for t in cc)
    hold = [t for t in trace if t[0] == 3]
    assert hold[-1][2] == pytest.approx(4.2 - 0.005, abs=0.001) and abs(hold[-1][1]) <= 2.009 / 50 + 1e-9
    assert all(t[1] == 0.0 for t in trace if t[0] == 1)
    # 1C from SOC 0.85 to 3.0 V: 1.613 Ah; back up: CC 1.623 Ah, CV 0.274 Ah
    assert s[0]['charge_ah'] == pytest.approx(1.6133, abs=0.002)
    assert s[2]['charge_ah'] == pytest.approx(-1.6234, abs=0.002)
    assert s[3]['charge_ah'] == pytest.approx(-0.2740, abs=0.003)


def test_the_cv_hold_is_stable_with_a_resistance_up_to_four_times_the_assumed():
    # OCV 3.973 V at SOC 0.8: a hold at 4.0 V charges a few hundred mA, on a reading 7 periods
    # old. K = g R is a quarter of the delayed loop's bound at the assumed R: stable for 3.5x
    # that R; at 4.5x, K beyond the bound, it oscillates (to the clamp)
    for scale in (1.0, 3.5):
        _, _, _, trace = closed_loop('cgr18650a', 'Hold at 4.0 V for 600 s', soc=0.8, r_scale=scale)
        assert max(t[2] for t in trace) < 4.0 + (0.006 if scale == 1.0 else 0.013)
        assert max(abs(t[2] - 4.0) for t in trace[300:]) < 0.0005, scale
    _, _, _, trace = closed_loop('cgr18650a', 'Hold at 4.0 V for 600 s', soc=0.8, r_scale=4.5)
    assert max(abs(t[2] - 4.0) for t in trace[300:]) > 0.05


def test_a_cell_the_sim_does_not_use_and_a_parallel_pack():
    # chen2006 (0.85 Ah class) as a 2s2p pack: C-rates against its own capacity, currents per cell x 2
    c = load_cell_parameters('chen2006')
    run, model, moved, trace = closed_loop('chen2006', 'Discharge at C/2 for 10 minutes; Rest for 5 minutes',
                                           soc=0.9, series=2, parallel=2, bench=BenchRange('x', 6.0, 2.0))
    i_pack = 0.5 * c.capacity_c / 3600.0 * 2
    assert trace[0][1] == pytest.approx(i_pack, rel=1e-12)
    assert moved == pytest.approx(i_pack * 600.0, rel=1e-9)
    assert math.isclose(run.summary()[0]['end_s'], 600.0)


def test_a_fast_cc_charge_hands_over_to_the_hold_under_the_limit_at_the_default_period():
    # 1.4 A (0.7C) until 4.2 V then a hold at 4.2 V: at 1 s the lagged hold lets the voltage ring
    # 2 mV over the cell's 4.2 V (the supervisor would stop it); at the default 0.2 s it stays
    # 3 mV under (0.02 mV with the charge ended at the rating rather than at the hold's margin)
    from hail_supervisor.protocols import DEFAULT_PERIOD_S
    text = 'Discharge at 1C for 120 s; Rest for 60 s; Charge at 1.4 A until 4.2 V; Hold at 4.2 V for 60 s'
    peak = {}
    for period in (1.0, DEFAULT_PERIOD_S):
        run, _, _, trace = closed_loop('cgr18650a', text, soc=0.85, period_s=period)
        assert [r['ended'].split()[-1] for r in run.summary()] == ['s', 's', 'margin)', 's']
        peak[period] = max(t[2] for t in trace)
    assert peak[1.0] > 4.201 and 4.195 < peak[DEFAULT_PERIOD_S] < 4.198


def test_the_characterization_is_a_protocol_of_the_cell_on_the_bench(tmp_path):
    from hail_supervisor.protocols import bench_pack, characterization_text
    b = load_bench(resolve_config('emulated', 'benches'))
    text = characterization_text(bench_pack(b), pulses=3, rest_s=60)
    steps, pack, _ = plan_protocol(b, text)
    kinds_ = [s.kind for s in steps]
    assert kinds_[:8] == ['charge', 'hold', 'rest', 'discharge', 'rest', 'charge', 'hold', 'rest']
    assert kinds_[8:] == ['discharge', 'rest', 'discharge', 'rest'] * 3
    assert steps[3].text == 'Discharge at C/10 until 3 V' and steps[1].text == 'Hold at 4.2 V until C/50'
    # another cell on the bench: its own ratings and capacity (chen2006: 2.5-4.2 V)
    data = read_yaml(resolve_config('emulated', 'benches'))
    data['test_cell'] = 'chen2006'  # 0.85 Ah class: the clamps at its rated currents
    data['command'].update(max_cell_current_a=0.85, min_cell_current_a=-0.425)
    other = bench_from_dict(data)
    steps2, pack2, _ = plan_protocol(other, characterization_text(bench_pack(other), pulses=2), 0.2)
    assert pack2.cell == 'chen2006' and pack2.capacity_ah != pack.capacity_ah
    assert steps2[3].text == f'Discharge at C/10 until {pack2.v_min:g} V'


def test_the_characterization_charges_at_what_the_bench_can_source():
    """#18: a 3 Ah cell's C/2 (1.5 A) is more than the emulated bench's supply sources (1.4 A):
    the first full charge then runs at the bench's 1.4 A and the plan accepts it; a cell whose C/2
    fits keeps C/2; an explicit rate the bench cannot source is refused, naming the figures."""
    from hail_supervisor.protocols import bench_pack, bench_range, characterization_text, default_charge_rate
    data = read_yaml(resolve_config('emulated', 'benches'))
    data['test_cell'] = 'nmc3ah_synthetic'
    nmc = bench_from_dict(data)
    pack, rng = bench_pack(nmc), bench_range(nmc)
    assert (pack.capacity_ah, rng.source_a) == (3.0, 1.4)
    assert default_charge_rate(pack, rng) == '1.4 A'
    steps, _, _ = plan_protocol(nmc, characterization_text(pack, pulses=2, charge_rate='1.4 A'))
    assert steps[0].text == 'Charge at 1.4 A until 4.2 V'
    with pytest.raises(ProtocolError, match='bench emulated can source 1.4 A'):
        plan_protocol(nmc, characterization_text(pack, pulses=2))  # C/2 = 1.5 A
    cgr = load_bench(resolve_config('emulated', 'benches'))
    assert default_charge_rate(bench_pack(cgr), bench_range(cgr)) == 'C/2'
