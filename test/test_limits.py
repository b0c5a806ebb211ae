"""Supervisor limit checks (no ROS): each limit fires once, debounced, with its action."""

import pytest
from pydantic import ValidationError

from hail_msgs_py import records as r
from hail_supervisor.limits import Action, LimitMonitor, LimitsConfig


def pack(soc=0.8, v=19.5, cells=(), source='sim'):
    return r.PackState(0, source, v, 1.0, soc, cell_voltages_v=cells)


def test_defaults_are_the_seeds_window_and_limits():
    c = LimitsConfig()
    assert (c.soc_start, c.soc_stop, c.cell_voltage_min, c.cell_voltage_max, c.temperature_max) == \
        (0.85, 0.20, 3.0, 4.2, 45.0)


def test_config_takes_units_and_names_bad_keys():
    c = LimitsConfig.model_validate({'cell_voltage_min': '3100 mV', 'lost_after': '10 s',
                                     'actions': {'lost_sim': 'safe_stop'}})
    assert c.cell_voltage_min == pytest.approx(3.1) and c.actions.lost_sim is Action.SAFE_STOP
    with pytest.raises(ValidationError, match='temprature_max'):
        LimitsConfig.model_validate({'temprature_max': '45 degC'})
    with pytest.raises(ValidationError, match='cell_voltage_max'):
        LimitsConfig.model_validate({'cell_voltage_max': '4.2 A'})
    with pytest.raises(ValidationError, match='cell_voltage_min must be below'):
        LimitsConfig.model_validate({'cell_voltage_min': '4.3 V'})
    with pytest.raises(ValidationError, match='lost_sim'):
        LimitsConfig.model_validate({'actions': {'lost_sim': 'reboot'}})


def test_soc_stop_ends_the_trial_once_and_start_soc_is_checked():
    m = LimitMonitor(LimitsConfig(), test_series=5)
    ev = m.on_sim_pack(pack(soc=0.80), 0.0)
    assert [e.kind for e in ev] == ['soc_start'] and ev[0].action is Action.WARN
    assert m.on_sim_pack(pack(soc=0.2001), 1.0) == []
    ev = m.on_sim_pack(pack(soc=0.1999), 2.0)
    assert [(e.kind, e.action, e.level) for e in ev] == [('soc', Action.END_TRIAL, r.Level.OK)]
    # a trial that takes its start from the test pack (initial_soc_from: test_pack_ocv) expects none
    measured = LimitMonitor(LimitsConfig(), test_series=5, check_soc_start=False)
    assert measured.on_sim_pack(pack(soc=0.6), 0.0) == []
    assert '0.1999' in ev[0].message
    assert m.on_sim_pack(pack(soc=0.19), 3.0) == []  # latched


def test_cell_voltage_is_debounced_and_uses_the_worst_cell():
    m = LimitMonitor(LimitsConfig(debounce_samples=3), test_series=5)
    spike = pack(v=14.0, source='test_pack')  # 2.8 V per cell, one sample
    assert m.on_test_pack(spike, 0.0) == []
    assert m.on_test_pack(pack(v=19.0, source='test_pack'), 0.1) == []
    assert m.on_test_pack(spike, 0.2) == [] and m.on_test_pack(spike, 0.3) == []
    ev = m.on_test_pack(spike, 0.4)
    assert ev[0].kind == 'cell_voltage' and ev[0].action is Action.SAFE_STOP and ev[0].level is r.Level.ERROR
    m2 = LimitMonitor(LimitsConfig(debounce_samples=1), test_series=5)
    ev = m2.on_test_pack(pack(v=20.0, cells=(4.0, 4.0, 4.25, 3.9, 3.85), source='test_pack'), 0.0)
    assert ev and 'above 4.2 V' in ev[0].message and '4.250' in ev[0].message


def test_temperature_warns_then_trips():
    m = LimitMonitor(LimitsConfig(debounce_samples=2), test_series=5)
    t = lambda c: r.TemperatureReading(0, c)  # noqa: E731
    assert [e.kind for e in m.on_temperature(t(41.0), 0)] == ['temperature_warn']
    assert m.on_temperature(t(46.0), 1) == []
    ev = m.on_temperature(t(46.5), 2)
    assert ev[0].kind == 'temperature' and ev[0].action is Action.SAFE_STOP
    assert dict(ev[0].to_status().values)['action'] == 'safe_stop'


def test_bridge_trip_reported_by_the_bridge():
    m = LimitMonitor(LimitsConfig(), test_series=5)
    assert m.on_feedback(r.PackFeedback(0, 19.0, 1.0, 25.0), 0) == []
    ev = m.on_feedback(r.PackFeedback(0, 19.0, 0.0, 46.0, r.PackHealth.OVERHEAT, False), 1)
    assert ev[0].kind == 'bridge_trip' and 'OVERHEAT' in ev[0].message


def test_stale_then_lost_sources():
    m = LimitMonitor(LimitsConfig.model_validate({'stale_after': '2 s', 'lost_after': '5 s'}))
    assert m.check_silence(100.0) == []  # nothing heard yet: nothing is lost
    m.on_sim_pack(pack(soc=0.85), 0.0)
    m.heartbeat('bridge', 0.0)
    assert m.check_silence(1.0) == []
    ev = m.check_silence(3.0)
    assert sorted(e.kind for e in ev) == ['stale_bridge', 'stale_sim']
    m.heartbeat('bridge', 5.5)  # the bridge is fresh again (its stale warning re-arms)
    ev = m.check_silence(6.0)
    assert [(e.kind, e.action) for e in ev] == [('lost_sim', Action.RESTART)]
    m.rearm('lost_sim')
    assert m.check_silence(7.0) == []  # the sim is not watched again until it is heard from
    m.on_sim_pack(pack(soc=0.85), 7.5)
    m.heartbeat('bridge', 12.0)
    assert [e.kind for e in m.check_silence(13.0)] == ['lost_sim']  # lost again: a second restart


def test_the_bridge_is_not_lost_while_the_sim_is_silent():
    """Lockstep: the bridge only answers the sim's demands, so a lost (restarting) sim silences it
    too; that is the sim's loss, not the bridge's. Its silence counts again once the sim is back."""
    m = LimitMonitor(LimitsConfig.model_validate({'stale_after': '0.5 s', 'lost_after': '1.5 s'}))
    m.on_sim_pack(pack(soc=0.85), 0.0)
    m.heartbeat('bridge', 0.0)
    ev = m.check_silence(2.0)
    assert [(e.kind, e.action) for e in ev if e.kind.startswith('lost')] == [('lost_sim', Action.RESTART)]
    assert 'stale_bridge' in [e.kind for e in ev]  # a warning, not a safe stop
    m.rearm('lost_sim')
    assert m.check_silence(10.0) == []  # the sim restarting: the bridge waits with it
    m.on_sim_pack(pack(soc=0.85), 10.5)  # the sim is back
    assert m.check_silence(11.0) == []  # the bridge's silence counts from 10.0, not from 0.0
    m.on_sim_pack(pack(soc=0.85), 11.4)
    assert [e.kind for e in m.check_silence(11.6)] == ['lost_bridge']  # the sim runs, no reply


def test_a_bridge_leaving_active_unasked_is_a_safe_stop_once():
    m = LimitMonitor(LimitsConfig(), test_series=5)
    # starting up, and the shutdown sequence's own deactivate: nothing to report
    assert m.on_bridge_transition('configure', 'unconfigured', 'configuring', asked=False) == []
    assert m.on_bridge_transition('activate', 'inactive', 'activating', asked=False) == []
    assert m.on_bridge_transition('deactivate', 'active', 'deactivating', asked=True) == []
    ev = m.on_bridge_transition('error', 'active', 'errorprocessing', asked=False)
    assert [(e.kind, e.action, e.level) for e in ev] == [
        ('bridge_lifecycle', Action.SAFE_STOP, r.Level.ERROR)]
    assert 'left active unasked: error (active -> errorprocessing)' in ev[0].message
    assert m.on_bridge_transition('shutdown', 'active', 'shuttingdown', asked=False) == []  # latched


# ------------------------------------------------------------------ limits against the cell's hard bounds
# (#13 finding 8: each of these ran "complete" before; now refused before anything starts, naming the key)

TRIAL = 'uuv_lwv_3kt_hail_demo'


def _trial_with_limits(tmp_path, limits):
    import yaml

    from hail_msgs_py.configio import builtin_config_dir
    data = yaml.safe_load((builtin_config_dir('trials') / f'{TRIAL}.yaml').read_text())
    data['limits'] = limits
    path = tmp_path / 'trial.yaml'
    path.write_text(yaml.safe_dump(data))
    return path


def _bench(tmp_path, edit):
    """The emulated bench with ``edit`` (section -> updates, or top-level keys) applied."""
    import yaml

    from hail_msgs_py.configio import read_yaml, resolve_config
    b = read_yaml(resolve_config('emulated', 'benches'))
    for key, val in edit.items():
        if isinstance(val, dict):
            b[key] = {**b[key], **val}
        else:
            b[key] = val
    path = tmp_path / 'bench.yaml'
    path.write_text(yaml.safe_dump(b))
    return path


def test_the_shipped_cells_carry_their_hard_bounds():
    from hail_sim.battery import load_cell_parameters
    r = load_cell_parameters('cgr18650a').ratings
    assert (r.charge_voltage_max_v, r.discharge_voltage_min_v) == (4.2, 3.0)
    assert (r.charge_temperature_c, r.discharge_temperature_c) == ((0.0, 45.0), (-20.0, 60.0))
    assert (r.charge_current_max_a, r.discharge_current_max_a) == (1.4, 3.0)
    assert 'not the CGR18650A datasheet' in r.source    # says where the figures come from
    assert load_cell_parameters('chen2006').ratings.discharge_current_max_a == pytest.approx(0.85)


def test_a_cell_without_or_with_bad_ratings_is_refused(tmp_path):
    import yaml

    from hail_msgs_py.configio import ConfigError, builtin_config_dir
    from hail_msgs_py.limits import read_cell_ratings
    from hail_sim.battery import load_cell_parameters
    data = yaml.safe_load((builtin_config_dir('packs') / 'cgr18650a.yaml').read_text())
    bad = tmp_path / 'bad.yaml'
    bad.write_text(yaml.safe_dump({k: v for k, v in data.items() if k != 'ratings'}))
    with pytest.raises(ValidationError, match='ratings'):
        load_cell_parameters(bad)
    with pytest.raises(ConfigError, match='ratings: missing'):
        read_cell_ratings(bad)
    bad.write_text(yaml.safe_dump({**data, 'ratings': {**data['ratings'], 'charge_temperature_c': [45, 0]}}))
    with pytest.raises(ConfigError, match=r'ratings\.charge_temperature_c: need \[min, max\]'):
        read_cell_ratings(bad)


@pytest.mark.parametrize('limits, message', [
    ({'temperature_max': '200 degC'},
     "limits.temperature_max: 200 degC is above cell cgr18650a's discharge_temperature_c maximum 60 degC"),
    ({'cell_voltage_max': '5.0 V'},
     "limits.cell_voltage_max: 5 V is above cell cgr18650a's charge_voltage_max_v 4.2 V"),
    ({'cell_voltage_min': '2.5 V'}, 'limits.cell_voltage_min: 2.5 V is below cell cgr18650a'),
    ({'temperature_max': '-300 degC'}, 'limits.temperature_max: -300 degC is not above absolute zero'),
    ({'temperature_warn': '50 degC'},
     'limits: temperature_warn must not exceed temperature_max (50 degC, 45 degC)'),
])
def test_hail_sim_validate_refuses_limits_beyond_the_cell(tmp_path, capsys, limits, message):
    from hail_sim import cli
    assert cli.main(['validate', str(_trial_with_limits(tmp_path, limits))]) == 2
    err = capsys.readouterr().err
    assert message in err and 'Value error' not in err, err


def test_a_trial_limit_is_checked_against_the_test_cell_where_the_bench_charges(tmp_path):
    """50 degC is inside the cell's discharge range (to 60 degC): hail-sim validate and a
    discharge-only bench take it; the emulated bench may charge the pack (down to -1.4 A a cell),
    so the charge range's 45 degC is the ceiling there."""
    from hail_msgs_py.configio import ConfigError
    from hail_sim import cli
    from hail_supervisor.resolve import resolve_run
    trial = _trial_with_limits(tmp_path, {'temperature_warn': '40 degC', 'temperature_max': '50 degC'})
    assert cli.main(['validate', str(trial)]) == 0
    assert resolve_run(trial, bench='emulated_scpi').limit_values()['temperature_max'] == 50.0
    with pytest.raises(ConfigError, match="limits.temperature_max: 50 degC is above cell cgr18650a's "
                                          'charge_temperature_c maximum 45 degC'):
        resolve_run(trial, bench='emulated')


@pytest.mark.parametrize('edit, message', [
    ({'temperature': {'trip_c': 200.0}},
     "temperature.trip_c: 200 C is above cell cgr18650a's charge_temperature_c maximum 45 C"),
    ({'temperature': {'trip_c': -300.0, 'warn_c': -301.0}},
     'temperature.trip_c: -300 degC is not above absolute zero'),
    ({'supply': {'voltage_v': 30.0, 'ovp_v': 31.0}},
     'supply.voltage_v: 30 V is above the highest voltage 21 V of the 5-cell cgr18650a pack'),
    ({'supply': {'voltage_v': 30.0, 'ovp_v': 31.0}},
     'supply.ovp_v: 31 V is above the backstop (5% over) 22.05 V'),
    ({'supply': {'ovp_v': 20.5}}, 'supply.ovp_v: 20.5 V must be above supply.voltage_v 21 V'),
    ({'test_series': 50},
     'limits.fault_low_v: 15 V is below the lowest voltage 150 V of the 50-cell cgr18650a pack'),
    ({'test_series': 50}, 'supply.voltage_v: 21 V is below the lowest voltage 150 V'),
    ({'test_series': 4},
     'limits.fault_high_v: 21 V is above the backstop (5% over) 17.64 V of the 4-cell'),
    ({'load': {'undervoltage_v': 12.0}}, 'load.undervoltage_v: 12 V is below the lowest voltage 15 V'),
    ({'limits': {'warn_high_v': 21.2, 'fault_high_v': 21.5}},
     'limits.warn_high_v: 21.2 V is above the highest voltage 21 V'),
    ({'command': {'max_cell_current_a': 3.5}},
     "command.max_cell_current_a: 3.5 A is above cell cgr18650a's discharge_current_max_a 3 A"),
    ({'command': {'min_cell_current_a': -3.0}},
     "command.min_cell_current_a: -3 A charges faster than cell cgr18650a's charge_current_max_a 1.4 A"),
    ({'test_parallel': 2}, 'command.max_cell_current_a: 3 A x test_parallel 2 + supply 3 A exceeds the load '
                           'upper limit 6 A'),
    ({'command': {'max_test_current_a': 3.0}}, 'max_test_current_a: renamed max_cell_current_a, per cell'),
])
def test_bench_limits_must_fit_the_test_pack(tmp_path, edit, message):
    from hail_hw_bridge.config import load_bench
    from hail_msgs_py.configio import ConfigError
    from hail_supervisor.resolve import resolve_run
    bench = _bench(tmp_path, edit)
    with pytest.raises(ConfigError, match='invalid configuration in') as e:
        load_bench(bench)
    assert message in str(e.value) and 'Value error' not in str(e.value), str(e.value)
    with pytest.raises(ConfigError) as e:                   # hail trial / hail manifest
        resolve_run(TRIAL, bench=str(bench))
    assert message in str(e.value)


def test_the_current_clamp_is_per_cell_and_scales_with_test_parallel(tmp_path):
    """The shipped benches' pack clamps are the per-cell figures (test_parallel 1); two strings in
    parallel double them, and the bridge's command path clamps there."""
    from hail_hw_bridge.config import load_bench
    from hail_hw_bridge.core.safety import SafetyChain
    from hail_hw_bridge.core.settings import CoreSettings
    assert [(load_bench(n).min_test_current_a, load_bench(n).max_test_current_a)
            for n in ('emulated', 'emulated_scpi', 'hp6060b_analog')] == \
        [(-1.4, 3.0), (0.0, 3.0), (-1.4, 3.0)]
    two = load_bench(_bench(tmp_path, {'test_parallel': 2, 'command': {'load_upper_limit_a': 12.0}}))
    assert (two.min_test_current_a, two.max_test_current_a) == (-2.8, 6.0)
    s = CoreSettings.from_bench(two, 0.01)
    assert (s.min_test_current_a, s.max_test_current_a) == (-2.8, 6.0)
    path = SafetyChain(s, 3.0, 10_000_000).command
    assert path.test_current(1e9, 10.0) == 6.0 and path.test_current(-1e9, 10.0) == -2.8


def _loop(m, t, v=20.08, i=0.01, temp=25.0, now=None):
    """A loop reading stamped t s of sim time, received at ``now`` (wall, default t)."""
    return m.on_test_pack(r.PackState(round(t * 1e9), 'test_pack', v, i, float('nan'), temperature_c=temp),
                          t if now is None else now)


def _logged(m, t, v=20.08, i=0.01, temp=25.0, now=None):
    return m.on_logger(r.PackState(round(t * 1e9), 'logger', v, i, float('nan'), temperature_c=temp),
                       t if now is None else now)


def test_the_logger_agreeing_with_the_loop_raises_nothing():
    m = LimitMonitor(LimitsConfig(), test_series=5)
    for k in range(100):  # 10 s of loop readings at 10 Hz, the logger every 2 s within its tolerance
        assert _loop(m, k * 0.1, v=20.08 - 1e-4 * k, i=0.01 + 1e-3 * (k % 7)) == []
        if k % 20 == 19:
            assert _logged(m, k * 0.1, v=20.08 - 1e-4 * k + 0.2, i=0.25, temp=27.9) == []


def test_a_stuck_loop_is_caught_by_the_independent_logger():
    """#13 finding 1: the loop stuck at 20.0754 V / 25.00 C while the pack fell to 13.08 V at 70 C;
    the logger read 13.07 V / 69.97 C. Two logger samples in a row outside the loop's range trip."""
    m = LimitMonitor(LimitsConfig(), test_series=5)
    for k in range(31):
        _loop(m, k * 0.1, v=20.0754, temp=25.0)
    assert [e.kind for e in _logged(m, 2.9, v=19.9)] == []  # 0.18 V off the stuck value: within 0.25 V
    ev = _logged(m, 3.0, v=13.07, temp=25.0)
    assert ev == []  # one sample: both the cell limit and the mismatch are debounced (2)
    for k in range(31, 51):
        _loop(m, k * 0.1, v=20.0754, temp=25.0)
    ev = _logged(m, 5.0, v=13.07, temp=69.97)
    kinds = {e.kind: e for e in ev}
    assert set(kinds) == {'logger_cell_voltage', 'logger_mismatch'}
    assert kinds['logger_cell_voltage'].action is Action.SAFE_STOP
    assert '2.614 V a cell' in kinds['logger_cell_voltage'].message
    mismatch = kinds['logger_mismatch']
    assert mismatch.action is Action.SAFE_STOP and mismatch.level is r.Level.ERROR
    assert 'voltage: logger 13.070 V, loop 20.075..20.075 V' in mismatch.message
    # and the logger's temperature alone trips on its own limit after two samples
    assert [e.kind for e in _logged(m, 7.0, v=13.07, temp=69.97)] == ['logger_temperature']


def test_an_open_loop_temperature_sensor_is_caught_by_the_logger():
    """#13 finding 2: the LM35 open circuit reads 0 C in the loop; the logger still reads 25 C."""
    m = LimitMonitor(LimitsConfig(logger_debounce_samples=1), test_series=5)
    for k in range(21):
        m.on_temperature(r.TemperatureReading(0, 0.0), k * 0.1)
        _loop(m, k * 0.1, temp=float('nan'))  # the bridge's test-pack state carries no temperature
    ev = _logged(m, 2.0, temp=25.0)
    assert [e.kind for e in ev] == ['logger_mismatch'] and 'temperature: logger 25.000 C, loop 0.000..0.000' \
        in ev[0].message


def test_the_logger_is_compared_with_loop_readings_near_its_own_stamp():
    m = LimitMonitor(LimitsConfig(logger_window='10 s', logger_debounce_samples=1), test_series=5)
    _loop(m, 0.0, v=17.0)
    for k in range(1, 11):  # a gap in the loop's readings from 0 to 30 s of sim time, then 20 V
        _loop(m, 30.0 + k, v=20.0)
    # stamped 20 s: nothing of the loop's within 10 s of it (the gap): nothing to compare
    assert _logged(m, 20.0, v=20.0, now=45.0) == []
    assert [e.kind for e in _logged(m, 35.0, v=17.0, now=45.0)] == ['logger_mismatch']


def test_a_logger_burst_far_behind_the_loop_in_fast_lockstep_is_no_mismatch():
    """#18: lockstep runs sim time some 40x faster than the wall clock and the bridge reads the
    logger every 2 s of wall time, so its samples arrive in bursts up to 80 s of sim time behind the
    loop's readings while the voltage falls 3 mV a second a cell near the end of a discharge.
    Compared by receipt time (the last 10 s of wall time) the burst's first samples read 0.1-0.2 V
    off the loop's recent range (a false logger_mismatch stop); by their stamps they agree."""
    m = LimitMonitor(LimitsConfig(logger_debounce_samples=1), test_series=5)
    pack_v = lambda t: 18.0 - 0.015 * t  # noqa: E731 - 3 mV/s a cell on 5 cells
    for k in range(900):  # 180 s of sim time at 0.2 s in 4.5 s of wall time
        _loop(m, 0.2 * k, v=pack_v(0.2 * k), now=0.005 * k)
    # the logger's 2 s samples of the first 160 s arrive now, at 4.5 s of wall time
    events = [e for t in range(2, 162, 2) for e in _logged(m, float(t), v=pack_v(t) + 0.004, now=4.5)]
    assert events == []
    # a logger 0.6 V (0.12 V a cell) off is still caught in the burst: beyond the tolerance of
    # 0.25 V past the 0.3 V the loop's readings span within 10 s either side of its stamp
    ev = _logged(m, 100.0, v=pack_v(100) - 0.6, now=4.5)
    assert [e.kind for e in ev] == ['logger_mismatch']
    assert 'loop 16.350..16.650 V' in ev[0].message, ev[0].message


def test_a_logger_sample_ahead_of_the_loop_waits_for_its_readings():
    m = LimitMonitor(LimitsConfig(logger_debounce_samples=1), test_series=5)
    for k in range(10):
        _loop(m, 0.1 * k, v=20.0)
    assert _logged(m, 2.0, v=17.0) == []  # the loop is at 0.9 s: compared once it reaches 2 s
    for k in range(10, 20):
        assert _loop(m, 0.1 * k, v=20.0) == []
    ev = _loop(m, 2.0, v=20.0)
    assert [e.kind for e in ev] == ['logger_mismatch'] and 'sample at 2.000 s' in ev[0].message


def test_a_restart_from_a_snapshot_starts_the_comparison_again():
    m = LimitMonitor(LimitsConfig(logger_debounce_samples=1), test_series=5)
    for k in range(50):
        _loop(m, 0.1 * k, v=17.0)
    # the sim restarts from its snapshot at 2 s: the pack now reads 20 V (readings before the
    # restart would say a 20 V logger sample mismatches)
    for k in range(20, 40):
        _loop(m, 0.1 * k, v=20.0, now=10.0 + 0.1 * k)
    assert _logged(m, 3.0, v=20.0, now=14.0) == []


@pytest.mark.parametrize('edit, connection', [
    ({}, 'blocking_diode'),
    ({'supply': {'dialect': 'dp800', 'connection': 'parallel'}}, 'parallel'),
])
def test_the_emulator_wires_its_supply_as_the_run_bench_says(tmp_path, edit, connection):
    """hail-bench --manifest takes the supply's connection from the run's bench, so the
    emulated crowbar shorts the pack only where the bench file wires the supply across it."""
    from hail_hw_bridge.emulator import parse_args
    from hail_msgs_py.manifest import write_manifest
    from hail_supervisor.resolve import resolve_run
    manifest = write_manifest(tmp_path / 'manifest.json',
                              resolve_run(TRIAL, bench=str(_bench(tmp_path, edit))))
    assert parse_args(['--manifest', str(manifest)]).supply_connection == connection
    assert parse_args(['--manifest', str(manifest), '--supply-connection',
                       'parallel']).supply_connection == 'parallel'


def test_the_emulated_packs_start_state_is_in_the_run_manifest(tmp_path):
    """The emulated test pack's start SOC and temperature are the record's (manifest.emulator), and
    hail-bench --manifest starts its pack there: a fit's --soc0 or a check against the emulator's
    own state reads them from the run, not from hail-bench's defaults."""
    from hail_hw_bridge.emulator import parse_args
    from hail_msgs_py.manifest import load_manifest, write_manifest
    from hail_supervisor.resolve import resolve_run
    m = resolve_run(TRIAL, bench='emulated')
    assert (m.emulator.soc, m.emulator.temperature_c) == (0.85, 25.0)
    m = m.model_copy(update={'emulator': m.emulator.model_copy(update={'soc': 0.6, 'temperature_c': 31.0})})
    path = write_manifest(tmp_path / 'manifest.json', m)
    assert load_manifest(path).emulator.soc == 0.6
    args = parse_args(['--manifest', str(path)])
    assert (args.soc, args.temperature) == (0.6, 31.0)


def test_a_runs_emulator_asks_for_sched_fifo_below_the_sim(tmp_path):
    """The emulator stands for instruments with processors of their own: started for a run
    (hail-bench --manifest, realtime or lockstep) it asks for SCHED_FIFO below the sim's deadline
    thread; started by hand without one it does not ask."""
    from hail_hw_bridge.emulator import EMULATOR_PRIORITY, parse_args
    from hail_msgs_py.manifest import write_manifest
    from hail_supervisor.resolve import resolve_run
    assert 0 < EMULATOR_PRIORITY < 79  # the sim: deadline thread 80, executor 79
    for timing in ('realtime', 'lockstep'):
        manifest = write_manifest(tmp_path / f'{timing}.json',
                                  resolve_run(TRIAL, bench='emulated', timing=timing))
        assert parse_args(['--manifest', str(manifest)]).realtime_priority == EMULATOR_PRIORITY
        assert parse_args(['--manifest', str(manifest), '--realtime-priority', '0']).realtime_priority == 0
    assert parse_args([]).realtime_priority == 0
