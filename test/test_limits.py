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
