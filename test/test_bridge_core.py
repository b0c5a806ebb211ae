"""Bridge cores: scaling, command clamp, quantisation, median, LM35 trip, limits, watchdog; and
BridgeCore end to end against the emulator, every injected fault ending in the safe state."""

from __future__ import annotations

import json
import math
import random
import re

import pytest

from hail_hw_bridge.config import bench_from_dict, load_bench
from hail_hw_bridge.core.bridge_core import (DEAD, GOOD, OVERHEAT, OVERVOLTAGE, UNSPEC_FAILURE,
                                             WATCHDOG, BridgeCore, CoreSettings)
from hail_hw_bridge.core.build import build_instruments
from hail_hw_bridge.core.command import CommandPath, quantise, seed_upper_limit
from hail_hw_bridge.core.filters import RunningMedian
from hail_hw_bridge.core.protection import (CommandWatchdog, Plausibility, ThermalTrip,
                                            VoltageLimits, lm35_celsius)
from hail_hw_bridge.core.scaling import PackScaling
from hail_hw_bridge.drivers.scpi import ScpiLink
from hail_hw_bridge.drivers.scpi_load import LOAD_DIALECTS
from hail_hw_bridge.emulator.launcher import EmulatorProcess
from hail_hw_bridge.transport import VisaTransport
from hail_sim.config import ConfigError

# ------------------------------------------------------------------ pure cores


def test_seed_scaling_eq_2_1_and_2_2():
    lwv = PackScaling(sim_series=7, sim_parallel=111)        # appendix A.1 state 1
    assert lwv.test_current(111.0) == pytest.approx(1.0)     # I_5cells = I_pack / m
    assert lwv.sim_voltage(20.0) == pytest.approx(28.0)      # V_pack = n V_5cells / 5
    assert lwv.sim_current(lwv.test_current(-37.5)) == pytest.approx(-37.5)
    assert lwv.test_voltage(lwv.sim_voltage(19.3)) == pytest.approx(19.3)
    two = PackScaling(sim_series=14, sim_parallel=44, test_series=5, test_parallel=2)
    assert two.test_current(44.0) == pytest.approx(2.0) and two.sim_voltage(20.0) == 56.0
    with pytest.raises(ValueError, match='sim_parallel must be a positive integer'):
        PackScaling(7, 0)


def test_command_clamp_sign_magnitude_slew_and_load_range():
    p = CommandPath(min_a=-3.0, max_a=3.0, slew_a_per_s=1000.0, supply_offset_a=3.0,
                    load_upper_limit_a=seed_upper_limit(3.0))
    assert p.load_upper_limit_a == 6.0
    assert p.test_current(0.5, 0.001) == 0.5
    assert p.test_current(10.0, 0.001) == 1.5            # slew: 1 A per ms
    assert p.test_current(10.0, 0.01) == 3.0             # magnitude
    assert p.load_command(3.0) == 6.0
    assert p.test_current(-500.0, 1.0) == -3.0           # the seed's runaway regen: clamped
    assert p.load_command(-3.0) == 0.0
    assert p.test_current(math.nan, 1.0) == 0.0
    c = p.counters
    assert (c.high, c.low, c.slew, c.nonfinite) == (2, 1, 1, 1)
    q = CommandPath(min_a=0.0, max_a=5.0, load_upper_limit_a=6.0, quantum_a=0.02)
    assert q.test_current(-2.0, 1.0) == 0.0              # no charging without a supply
    assert q.load_command(1.234) == pytest.approx(1.24)
    assert quantise(0.009, 0.02) == 0.0 and quantise(0.011, 0.02) == pytest.approx(0.02)
    with pytest.raises(ValueError, match='load cannot source'):
        CommandPath(min_a=-1.0, max_a=1.0, supply_offset_a=0.0)
    with pytest.raises(ValueError, match='exceeds the load upper limit'):
        CommandPath(min_a=0.0, max_a=5.0, supply_offset_a=3.0, load_upper_limit_a=6.0)


def test_running_median_matches_sorted_window_and_removes_bursts():
    rng = random.Random(4)
    med = RunningMedian(7)
    xs = [rng.gauss(19.5, 0.01) for _ in range(500)]
    for k in range(0, 500, 50):
        xs[k:k + 3] = [25.0, 14.0, 30.0]                 # bursts of (w-1)/2 = 3 samples
    out = [med.update(x) for x in xs]
    for k in range(6, 500):
        assert out[k] == sorted(xs[k - 6:k + 1])[3]
    assert max(abs(v - 19.5) for v in out[6:]) < 0.05    # spikes gone
    st = med.get_state()
    m2 = RunningMedian(7)
    m2.set_state(st)
    assert m2.update(19.6) == med.update(19.6)
    assert math.isnan(RunningMedian(3).value)
    with pytest.raises(ValueError, match='odd'):
        RunningMedian(4)


def test_lm35_and_thermal_trip_debounced():
    assert lm35_celsius(0.451) == pytest.approx(45.1)
    t = ThermalTrip(45.0, 40.0, debounce=3)
    assert not t.update(46.0) and not t.update(25.0)     # a spike does not trip
    assert not t.update(45.0) and not t.update(45.2)
    assert t.update(45.1) and t.tripped
    assert '45.10 C at or above the 45 C trip' in t.reason
    assert not t.update(20.0) and t.tripped              # latched
    t2 = ThermalTrip(debounce=1)
    assert t2.update(math.nan)                           # dead sensor trips


def test_voltage_limits_two_tiers():
    lim = VoltageLimits(15.0, 15.5, 20.8, 21.0, debounce=2)
    assert lim.update(20.9) == ('', '') and lim.warning == 'high'
    assert lim.update(21.2) == ('', '')
    kind, why = lim.update(21.3)
    assert kind == 'over' and '21.300 V above the 21 V limit' in why
    lim2 = VoltageLimits(debounce=1)
    assert lim2.update(14.9)[0] == 'under'
    with pytest.raises(ValueError):
        VoltageLimits(15.0, 21.0, 20.0, 21.0)


def test_plausibility_current_budget_and_stuck():
    p = Plausibility(0.045, 0.05, debounce=3, stuck_periods=5)
    for _ in range(10):
        assert p.update(2.0, 19.5 + random.random() * 1e-3, 2.08) == ''   # within 4.5 % + 50 mA
    p.update(2.0, 19.5, 2.5)
    p.update(2.0, 19.51, 2.5)
    assert 'differs from the command' in p.update(2.0, 19.52, 2.5)
    s = Plausibility(debounce=1000, stuck_periods=5)
    msgs = [s.update(1.0 + 0.1 * k, 19.5, 1.0) for k in range(8)]
    assert msgs[:5] == [''] * 5 and 'readings stuck at 19.5000 V' in msgs[5]


def test_realtime_watchdog_is_the_bench_files():
    bench = load_bench('emulated')
    assert CoreSettings.from_bench(bench, 0.001, lockstep=False).watchdog_periods == 50
    assert CoreSettings.from_bench(bench, 0.001, lockstep=True).watchdog_periods == 2000
    slow = CoreSettings.from_bench(bench, lockstep=False, io_period_s=0.5)   # a trial's 0.5 s
    assert slow.io_period_s == 0.5 and slow.watchdog_periods == 50        # 25 s
    assert CoreSettings.from_bench(bench, lockstep=True, io_period_s=0.5).watchdog_periods == 50


def test_watchdog_counts_io_periods():
    w = CommandWatchdog(periods=5, period_ns=1_000_000)
    assert not w.check(10**9)                            # not armed
    w.arm(0)
    w.feed(1_000_000)
    assert not w.check(6_000_000)
    assert w.check(6_000_001) and w.expired
    assert not w.check(7_000_000)                        # reported once


def test_bench_config_validation_names_the_key():
    assert load_bench('emulated').supply.current_a == 3.0
    base = {'kind': 'bench', 'name': 'x', 'load': {'driver': 'scpi', 'resource': 'r'}}
    with pytest.raises(ConfigError, match=r'load\.bogus: unknown key'):
        bench_from_dict({**base, 'load': {**base['load'], 'bogus': 1}})
    with pytest.raises(ConfigError, match='median_window must be odd'):
        bench_from_dict({**base, 'median_window': 10})
    with pytest.raises(ConfigError, match='needs a supply section'):
        bench_from_dict({**base, 'command': {'min_cell_current_a': -1.0}})
    with pytest.raises(ConfigError, match=r"driver 'analog' needs an 'analog' section"):
        bench_from_dict({**base, 'load': {'driver': 'analog', 'resource': 'r'}})


# ------------------------------------------------------------------ BridgeCore on the emulator


@pytest.fixture(scope='module')
def emu(tmp_path_factory):
    ready = tmp_path_factory.mktemp('emu') / 'ready.json'
    with EmulatorProcess(['--lockstep', '--ready-file', str(ready), '--imperfections', 'seed',
                          '--seed', '11']) as e:
        e.endpoints_json = json.loads(ready.read_text())
        yield e


@pytest.fixture
def core(emu, request):
    emu.control('EMUL:FAULT:CLEAR')
    emu.control('EMUL:FAULT:OTEMP 25')      # an earlier over-temperature test leaves it hot
    emu.control('EMUL:IMP:PRES SEED')
    emu.control(f"EMUL:MODEL {load_bench(getattr(request, 'param', 'emulated')).load.dialect}")
    # the over-voltage test latches the supply's OVP, as a real supply does: clear it as an operator would
    sup = ScpiLink(VisaTransport(emu.resource('supply'), timeout_s=5.0))
    sup.write('OUTP:PROT:CLE')
    sup.transport.close()
    name = getattr(request, 'param', 'emulated')
    bench = load_bench(name)
    inst = build_instruments(bench, emu.endpoints_json, lockstep=True)
    c = BridgeCore(CoreSettings.from_bench(bench, 0.001, lockstep=True), PackScaling(7, 111), inst)
    yield c
    c.shutdown()
    assert emu.load_state()[0] is False
    assert emu.control('EMUL:SUPP?').startswith('0,')


_SIM_NS = [10**9]   # sim time only moves forward across the module's tests (one emulator)


def run(core, n, demand_a=111.0, period_ns=1_000_000):
    out = []
    for _ in range(n):
        out.append(core.step(_SIM_NS[0], demand_a))
        _SIM_NS[0] += period_ns
    return out


def test_activation_measures_the_test_packs_open_circuit_voltage(core, emu):
    """At activation the load's input is on at 0 A and the supply still off: the median of its
    readings there is the test pack's open-circuit voltage (a trial with initial_soc_from:
    test_pack_ocv starts its sim pack from it), in the instruments status a cell at a time."""
    from hail_msgs_py import contract
    core.configure()
    assert math.isnan(core.open_circuit_v)
    before = emu.pack_state()
    core.activate()
    assert before['i_pack'] == 0.0 and before['i_supply'] == 0.0   # at rest, the supply off
    assert core.open_circuit_v == pytest.approx(before['v_term'], abs=0.06)   # the seed's DAQ errors
    # the voltage filter starts from these readings (the pack at rest before the first demand):
    # one spike among the first loop readings is outvoted, not averaged in
    assert len(core.median) == 5 and core.median.value == pytest.approx(core.open_circuit_v, abs=1e-12)
    status = next(d for d in core.diagnostics() if d['name'] == contract.BRIDGE_INSTRUMENTS_STATUS)
    assert float(status['values'][contract.OPEN_CIRCUIT_CELL_KEY]) == pytest.approx(
        core.open_circuit_v / 5, abs=1e-6)
    core.deactivate()


def test_core_closed_loop_analog_seed_bench(core, emu):
    core.configure()
    assert core.readback['load'] == {'current_range_a': 6.0, 'current_protection_a': 6.6}
    assert core.unavailable['load'] == {'undervoltage_v': LOAD_DIALECTS['hp6060b'].unavailable[0][1]}
    assert emu.load_state()[0] is False
    core.activate()
    samples = run(core, 300, demand_a=111.0 * 2.0)        # 2 A per test cell string
    last = samples[-1]
    assert last.health == GOOD and last.load_on
    assert last.test_cmd_a == pytest.approx(2.0)
    assert last.load_cmd_a == pytest.approx(5.0)          # + the supply's 3 A
    st = emu.pack_state()
    # appendix A trims cancel the programming gain; the seed command error remains (< 4.5 %)
    assert abs(st['i_load'] / 5.0 - 1) < 0.05 and st['i_supply'] == pytest.approx(3.0)
    assert last.v_filt == pytest.approx(st['v_term'], abs=0.06)   # spikes filtered away
    assert last.v_sim == pytest.approx(last.v_filt * 7 / 5)
    assert last.temperature_c == pytest.approx(st['temperature_c'], abs=0.5)
    assert float(emu.control('EMUL:TIME?')) == (_SIM_NS[0] - 1_000_000) * 1e-9   # lockstep
    assert core.deactivate() == []
    assert emu.load_state()[0] is False


def test_adc_spikes_do_not_reach_the_temperature_or_trip(core, emu):
    """The LM35 shares the DAQ's spiky ADC: 0.5 V spikes are 50 C. With a spike in 3 % of the
    samples (three times the seed preset) the median keeps the published temperature within the
    ADC noise of the pack's, and the 45 C trip stays quiet."""
    emu.control('EMUL:IMP spike_prob,0.03')
    emu.control('EMUL:IMP spike_v,0.5')
    core.configure()
    core.activate()
    temps = [s.temperature_c for s in run(core, 2000, demand_a=111.0 * 0.5)]
    pack_c = emu.pack_state()['temperature_c']
    assert core.trip is None
    assert max(abs(t - pack_c) for t in temps[10:]) < 1.0, (min(temps), max(temps), pack_c)


@pytest.mark.parametrize('core', ['emulated_scpi'], indirect=True)
def test_core_scpi_bench_and_watchdog(core, emu):
    core.configure()
    core.activate()
    s = run(core, 50, demand_a=111.0 * 1.5)[-1]
    assert s.i_load == pytest.approx(emu.pack_state()['i_load'], abs=0.01)   # readback error
    assert s.i_sim == pytest.approx(s.i_load * 111, rel=1e-9)
    # lockstep: at least 2 s of wall time (the bench file says 50 periods)
    assert core.watchdog.periods == 2000
    core.watchdog.last_ns -= core.watchdog.timeout_ns + 1  # as if 2 s passed without a command
    trip = core.check_watchdog()
    assert trip.health == WATCHDOG and 'no command for 2000 I/O periods (2000 ms)' in trip.reason
    assert trip.safe_state_problems == []
    assert emu.load_state()[:2] == (False, 0.0)
    assert run(core, 1)[0].load_on is False                # no I/O after a trip


def test_watchdog_first_command_timeout(core, emu):
    core.s.first_command_timeout_s = 0.0
    core.configure()
    core.activate()
    assert emu.load_state()[0] is True
    trip = core.check_watchdog()
    assert trip.health == WATCHDOG and 'no first command within 0 s' in trip.reason
    assert emu.load_state()[0] is False


@pytest.mark.parametrize('fault,health,match', [
    ('EMUL:FAULT:OTEMP 46', OVERHEAT, 'at or above the 45 C trip'),
    ('EMUL:FAULT:OVOLT 3.0', OVERVOLTAGE, 'above the 21 V limit'),
    ('EMUL:FAULT:UVOLT 5.5', DEAD, 'below the 15 V limit'),
    ('EMUL:FAULT:GARB daq', UNSPEC_FAILURE, 'not ASCII'),
    ('EMUL:FAULT:MUTE daq', UNSPEC_FAILURE, 'no reply within 500 ms'),
    ('EMUL:FAULT:DROP daq', UNSPEC_FAILURE, 'closed by the instrument|reset|Broken pipe|refused'),
])
def test_injected_faults_end_in_safe_state(core, emu, fault, health, match):
    core.configure()
    core.activate()
    run(core, 20, demand_a=111.0)
    emu.control(fault)
    samples = run(core, 20, demand_a=111.0)
    tripped = [s for s in samples if s.health != GOOD]
    assert tripped and tripped[0].health == health
    assert core.state == 'tripped'
    assert core.trip.health == health
    import re
    assert re.search(match, core.trip.reason), core.trip.reason
    # the load's input is off and the supply is off, whatever link failed
    assert emu.load_state()[0] is False
    assert emu.control('EMUL:SUPP?').startswith('0,')
    # the replies say the load is off only where the bridge read that back: a failed DAQ is the
    # analog load's programming and monitor path, so there the safe state is NOT confirmed (its
    # AO cannot be read back) though the emulator shows the load off
    confirmed = 'daq' not in fault
    assert core.safe.confirmed is confirmed, core.safe.message
    assert all(s.load_on is not confirmed for s in samples[samples.index(tripped[0]):])


def test_configure_refuses_a_hot_pack(core, emu):
    emu.control('EMUL:FAULT:OTEMP 47')
    from hail_hw_bridge.errors import InstrumentError
    with pytest.raises(InstrumentError, match=r'temperature sensor reads 4[67]\.\d\d C'):
        core.configure()
    assert core.state == 'unconfigured' and emu.load_state()[0] is False


def test_stuck_readings_and_under_voltage_trip(core, emu):
    core.configure()
    core.activate()
    run(core, 20, demand_a=111.0)
    emu.control('EMUL:FAULT:STUCK ON')
    for k in range(1, 400):
        run(core, 1, 111.0 * (0.5 + (k % 20) * 0.1))
        if core.trip:
            break
    assert core.trip.health == UNSPEC_FAILURE and 'readings stuck' in core.trip.reason
    assert emu.load_state()[0] is False
    emu.control('EMUL:FAULT:CLEAR')
    core.deactivate()
    core.configure()
    core.activate()
    core.vlimits.fault_low_v = 19.9                       # as if the pack were nearly empty
    run(core, 20, demand_a=111.0 * 3)
    assert core.trip.health == DEAD and 'below the 19.9 V limit' in core.trip.reason


def test_load_protection_seen_by_health_poll(core, emu):
    core.configure()
    core.activate()
    run(core, 5)
    emu.control('EMUL:MODEL chroma63600')                  # swap persona: a stranger answers
    emu.control('EMUL:MODEL hp6060b')
    assert core.poll_health() is None
    # the instrument drops its input on its own (as a latched protection would)
    import socket
    s = socket.create_connection(('127.0.0.1', emu.port('load')))
    s.sendall(b'INP OFF;*OPC?\n')
    s.recv(10)
    s.close()
    trip = core.poll_health()
    assert trip.health == UNSPEC_FAILURE and 'input turned off by the instrument' in trip.reason


def test_logger_channel(core, emu):
    core.configure()
    core.activate()
    before = core.read_logger()
    del before
    _SIM_NS[0] += 4_500_000_000
    run(core, 1)
    rows = core.read_logger()
    assert len(rows) >= 2 and all(b[0] - a[0] == pytest.approx(2.0)
                                  for a, b in zip(rows, rows[1:], strict=False))
    assert all(15 < r[1] < 21.5 for r in rows)
    assert core.read_logger() == []               # nothing new


def test_core_state_round_trips_with_the_emulator_bit_identical(core, emu):
    """get_state at a period boundary, then set_state after a fresh activation: the same demands
    give the same replies to the last bit (slew limiter, median, debounce counters, emulator pack,
    its noise generator and its time)."""
    core.configure()
    core.activate()

    def steps(n):
        out = []
        for k in range(n):
            out.append(core.step(_SIM_NS[0], 111.0 * (2.5 if (k // 7) % 2 else -1.5)))  # slew-limited
            _SIM_NS[0] += 1_000_000
        return out

    steps(40)
    saved, t_saved = core.get_state(), _SIM_NS[0]
    json.dumps(saved)  # JSON-able as it travels in a Trigger reply
    assert saved['emulator'] and len(saved['median']) == 15 and saved['last_stamp'] == t_saved - 1_000_000
    first = steps(60)
    core.deactivate()
    with pytest.raises(RuntimeError, match='inactive: no state to continue from'):
        core.get_state()
    core.activate()                      # resets the chain and programs 0 A, as a new bridge would
    core.set_state(saved)
    _SIM_NS[0] = t_saved
    second = steps(60)
    assert second == first
    assert len({s.v_sim for s in first}) > 10 and any(s.test_cmd_a != s.demand_a / 111 for s in first)
    bad = dict(saved, fingerprint='0' * 64)
    with pytest.raises(ValueError, match='other bridge settings'):
        core.set_state(bad)
    core.deactivate()


def test_power_cycled_load_is_reconnected_and_its_safe_state_read_back(core, emu):
    """The load loses its power mid-run (EMUL:FAULT:POWER load,1: its links drop for 1 s; the
    analog bench's loop runs on the DAQ, the health poll finds the load's SCPI link gone): the
    trip's safe state reconnects within the bench's reconnect_s (3 s) and confirms the safe state
    from what the load reads back (input off, setpoint 0, 0 A)."""
    core.configure()
    core.activate()
    run(core, 20, demand_a=111.0 * 1.5)
    assert emu.load_state()[0] is True
    emu.control('EMUL:FAULT:POWER load,1.0')
    trip = core.poll_health()
    assert trip.health == UNSPEC_FAILURE and core.state == 'tripped'
    assert re.search('health poll: load: .*(closed by the instrument|reset|Broken pipe)', trip.reason)
    safe = core.safe
    assert safe.confirmed, safe.message
    assert safe.attempts > 1 and safe.reconnects >= 1 and 0.5 < safe.elapsed_s < 30
    assert safe.readings['load input'] == 'off' and safe.readings['load setpoint_a'] == 0.0
    assert abs(safe.readings['load current_a']) < 1e-6 and safe.readings['supply output'] == 'off'
    assert abs(safe.readings['load programming_v']) < 1e-6
    assert safe.message.startswith('safe state confirmed: supply output off, ')
    assert ('load input off, load setpoint 0.0000 A, load current 0.0000 A, load programming '
            '0.0000 V (read back) (') in safe.message
    assert core.trip.safe_state_problems == []
    assert emu.load_state()[:3] == (False, 0.0, 0.0)          # the truth
    assert emu.control('EMUL:SUPP?').startswith('0,')
    diags = {d['name']: d for d in core.diagnostics()}
    diag = diags['hail_bridge: safe state']
    assert diag['level'] == 0 and diag['values']['confirmed'] == 'true'
    # the link recovery before the writes, per instrument (the analog load: its SCPI and DAQ links)
    assert diag['values']['load_link'].startswith('confirmed (SCPI: ') and 'DAQ: ' in \
        diag['values']['load_link'] and diag['values']['supply_link'].startswith('confirmed')
    # the generic supply's backstops it does not have are said so, never reported as set
    inst = diags['hail_bridge: instruments']['values']
    assert inst['supply_ovp_v'] == '21.5' and 'supply_ocp_a' not in inst
    assert 'no over-current protection' in inst['supply_ocp_a_unavailable']
    assert inst['supply_watchdog_unavailable'] == 'generic SCPI has no host watchdog command'


@pytest.mark.parametrize('core', ['emulated_scpi'], indirect=True)
def test_dropped_load_link_is_not_called_safe_and_is_retried(core, emu):
    """EMUL:FAULT:DROP load: only the link is lost, so the load stays on at its setpoint (the
    emulator's own state says so). The bridge must not claim otherwise: after reconnecting for
    reconnect_s its safe state is NOT confirmed, naming the load; once the link is back a retry
    turns the load off and confirms it."""
    core.configure()
    core.activate()
    run(core, 30, demand_a=111.0 * 1.5)
    emu.control('EMUL:FAULT:DROP load')
    samples = run(core, 3, demand_a=111.0 * 1.5)
    assert samples[0].health == UNSPEC_FAILURE
    safe = core.safe
    assert not safe.confirmed and core.safe_pending
    assert safe.message.startswith('safe state NOT confirmed: load: ')
    assert re.search('refused|cannot open', safe.message), safe.message
    assert 2.5 < safe.elapsed_s < 30 and safe.attempts >= 3     # reconnect_s = 3 s, then gave up
    assert core.trip.safe_state_problems == safe.problems
    on, setpoint, i_load, _ = emu.load_state()                   # the truth: still on
    assert on is True and setpoint == pytest.approx(1.5, abs=0.01) and i_load > 1.4
    diag = {d['name']: d for d in core.diagnostics()}['hail_bridge: safe state']
    assert diag['level'] == 2 and diag['values']['confirmed'] == 'false'
    assert core.retry_safe_state().confirmed is False           # still gone: still not safe
    emu.control('EMUL:FAULT:CLEAR')                              # the link comes back
    retry = core.retry_safe_state()
    assert retry.confirmed and retry.retries == 2, retry.message
    assert not core.safe_pending and core.retry_safe_state() is None
    assert emu.load_state()[:3] == (False, 0.0, 0.0)


def test_the_load_takes_what_a_supply_drooping_in_cv_really_gives(tmp_path):
    """At the top of a charge the supply (21.0 V, CV with a 50 mOhm droop) gives less than its
    3 A setting. Pack current = load - supply, so a load commanded "the pack's share + 3 A" would
    discharge the pack when the sim asks for a charge (and during a rest). The bridge measures the
    supply's current every 0.5 s of sim time and offsets the load by that: the pack gets the
    charge asked, and the pack current it reports (the analog 6060B has no current readback: the
    load's command minus the supply's measured current) is what the emulator's pack carried."""
    ready = tmp_path / 'ready.json'
    with EmulatorProcess(['--lockstep', '--ready-file', str(ready), '--soc', '0.99']) as e:
        bench = load_bench('emulated')
        inst = build_instruments(bench, json.loads(ready.read_text()), lockstep=True)
        c = BridgeCore(CoreSettings.from_bench(bench, 0.1, lockstep=True), PackScaling(7, 111), inst)
        try:
            c.configure()
            c.activate()
            stamp = 10**9
            for k in range(30):                       # 3 s at 0.1 s: six supply samples
                s = c.step(stamp + k * 100_000_000, -111.0 * 0.2)   # charge 0.2 A a string
            st = e.pack_state()
            assert c.trip is None
            assert st['i_supply'] < 2.0, st          # the supply is in CV, drooping
            assert s.test_cmd_a == pytest.approx(-0.2)
            # within the supply's drift over one sample interval (0.5 s)
            assert s.load_cmd_a == pytest.approx(st['i_supply'] - 0.2, abs=0.02), (s, st)
            assert st['i_pack'] == pytest.approx(-0.2, abs=0.02), st
            assert s.i_test == pytest.approx(st['i_pack'], abs=0.02), (s, st)
            assert s.i_sim == pytest.approx(111.0 * s.i_test)
        finally:
            c.shutdown()
