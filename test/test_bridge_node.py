"""The bridge lifecycle node as a process against the emulator: the demand/feedback loop, the
lifecycle guard, and every exit path leaving the emulated load's input off."""

from __future__ import annotations

import json
import math
import signal
import sys

import pytest

from harness import spin_until, wait_until, write_run_manifest
from hail_hw_bridge.emulator.launcher import EmulatorProcess
from hail_msgs_py import records as r
from hail_msgs_py.ros import RecordPublisher, create_record_subscription


@pytest.fixture
def emu(tmp_path):
    ready = tmp_path / 'bench.json'
    with EmulatorProcess(['--ready-file', str(ready), '--lockstep']) as e:
        e.ready_file = ready
        yield e


def bridge_args(emu, *extra, watchdog_periods=1000):
    """A lockstep run of the LWV (7s x 111p) on the emulated bench at a 1 ms I/O period: a 1 s
    watchdog by default (the test's own pauses, service calls and emulator queries, must not trip
    it); the lost-sim test uses the bench file's 50 periods."""
    manifest = write_run_manifest(emu.ready_file.with_name('manifest.json'), bench='emulated',
                                  timing='lockstep',
                                  sim={'fidelity': 'averaged', 'averaged_io_period': '1 ms'})
    result = emu.ready_file.with_name('bridge_result.json')
    result.unlink(missing_ok=True)
    return [sys.executable, '-m', 'hail_hw_bridge.bridge_node', '--ros-args',
            '-p', f'manifest:={manifest}', '-p', f'emulator_endpoints:={emu.ready_file}',
            '-p', f'result_file:={result}', '-p', f'watchdog_periods:={watchdog_periods}', *extra]


class Sim:
    """A stand-in for the sim: publishes demands, collects feedback by stamp."""

    def __init__(self, node):
        self.node = node
        self.pub = RecordPublisher(node, 'pack_current_demand')
        self.feedback: dict[int, r.PackFeedback] = {}
        self.sub = create_record_subscription(node, 'pack_feedback', self._on)
        self.t_ns = 10**9

    def _on(self, f):
        self.feedback[f.stamp_ns] = f

    def exchange(self, current_a: float, timeout: float = 10.0) -> r.PackFeedback:
        stamp = self.t_ns
        self.t_ns += 1_000_000
        self.pub.publish(r.PackCurrentDemand(stamp, current_a))
        return spin_until(self.node, lambda: self.feedback.get(stamp), timeout,
                          f'feedback for stamp {stamp}')


def exit_info(proc, emu) -> dict:
    """What the bridge wrote to its result file as it ended."""
    proc.wait_exit(15)
    return json.loads(emu.ready_file.with_name('bridge_result.json').read_text())


def test_loop_and_sigterm_mid_run_leaves_the_load_off(emu, node_process, rclpy_node):
    proc = node_process(bridge_args(emu, '-p', 'auto_start:=true'), name='bridge')
    proc.wait_for_output(r'bridge ready', timeout=30)
    assert emu.load_state()[0] is True
    sim = Sim(rclpy_node)
    spin_until(rclpy_node, lambda: sim.pub.subscription_count() > 0, 10, 'bridge subscription')
    fb = None
    for _ in range(60):
        fb = sim.exchange(111.0 * 1.5)                     # 1.5 A in the test pack
    st = emu.pack_state()
    assert fb.health == r.PackHealth.GOOD and fb.load_on
    assert st['i_load'] == pytest.approx(1.5 + 3.0, rel=1e-4)     # + the supply's 3 A
    assert st['i_pack'] == pytest.approx(1.5, abs=1e-3)
    assert fb.voltage_v == pytest.approx(st['v_term'] * 7 / 5, abs=0.01)   # eq. 2.2
    assert fb.current_a == pytest.approx(111.0 * 1.5)
    assert fb.temperature_c == pytest.approx(st['temperature_c'], abs=0.05)
    assert float(emu.control('EMUL:TIME?')) == pytest.approx((sim.t_ns - 1_000_000) * 1e-9)
    proc.send_signal(signal.SIGTERM)                     # mid-run, sim still "running"
    info = exit_info(proc, emu)
    assert proc.wait_exit(15) == 0
    assert info['why'].startswith('signal') and info['safe_state_problems'] == []
    assert emu.load_state()[:3] == (False, 0.0, 0.0)
    assert emu.control('EMUL:SUPP?').startswith('0,')


def test_lost_sim_trips_the_watchdog(emu, node_process, rclpy_node):
    proc = node_process(bridge_args(emu, '-p', 'auto_start:=true', watchdog_periods=50),
                        name='bridge')
    proc.wait_for_output(r'bridge ready', timeout=30)
    sim = Sim(rclpy_node)
    spin_until(rclpy_node, lambda: sim.pub.subscription_count() > 0, 10, 'bridge subscription')
    for _ in range(5):
        sim.exchange(111.0)
    # the sim goes silent: 50 periods (50 ms) later the bridge must be in the safe state
    m = proc.wait_for_output(r'bridge trip: (.*)$', timeout=10)
    trip = json.loads(m.group(1))
    assert trip['health'] == 'WATCHDOG_TIMER_EXPIRE' and trip['safe_state_problems'] == []
    assert emu.load_state()[0] is False
    fb = sim.exchange(111.0)                             # a late demand gets the trip back
    assert fb.health == r.PackHealth.WATCHDOG_TIMER_EXPIRE and not fb.load_on
    assert math.isfinite(fb.voltage_v)
    proc.send_signal(signal.SIGINT)
    assert exit_info(proc, emu)['trip']['health'] == 'WATCHDOG_TIMER_EXPIRE'
    assert proc.wait_exit(15) == 0


def test_lifecycle_services_and_invalid_transition_guard(emu, node_process, rclpy_node):
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState, GetState

    proc = node_process(bridge_args(emu), name='bridge')
    # the lifecycle services are the node's own, in its namespace (/hail by default)
    change = rclpy_node.create_client(ChangeState, '/hail/hail_bridge/change_state')
    get = rclpy_node.create_client(GetState, '/hail/hail_bridge/get_state')
    assert change.wait_for_service(timeout_sec=30) and get.wait_for_service(timeout_sec=10)

    def call(client, req):
        fut = client.call_async(req)
        return spin_until(rclpy_node, lambda: fut.done() and fut.result(), 15, 'service reply')

    def transition(tid):
        return call(change, ChangeState.Request(transition=Transition(id=tid))).success

    def state():
        return call(get, GetState.Request()).current_state.label

    assert state() == 'unconfigured'
    assert transition(Transition.TRANSITION_ACTIVATE) is False      # invalid: guarded
    assert proc.poll() is None and state() == 'unconfigured'
    assert transition(Transition.TRANSITION_CONFIGURE) is True
    assert state() == 'inactive' and emu.load_state()[0] is False
    assert transition(Transition.TRANSITION_ACTIVATE) is True
    wait_until(lambda: emu.load_state()[0], 5, 'load input on')
    assert transition(Transition.TRANSITION_DEACTIVATE) is True
    assert emu.load_state()[0] is False
    assert transition(Transition.TRANSITION_ACTIVATE) is True
    assert emu.load_state()[0] is True
    assert transition(Transition.TRANSITION_ACTIVE_SHUTDOWN) is True
    assert emu.load_state()[0] is False
    assert proc.wait_exit(15) == 0      # finalized: the process ends by itself
    info = exit_info(proc, emu)
    assert info['why'] == 'lifecycle shutdown' and info['safe_state_problems'] == []


def test_node_info_lists_the_demand_subscription_on_the_bridge(emu, node_process, rclpy_node):
    """`ros2 node info /hail_bridge` (the graph API it uses) shows the demand subscription on the
    bridge itself, no hidden helper node; the pump takes every demand and the executor none."""
    proc = node_process(bridge_args(emu, '-p', 'auto_start:=true'), name='bridge')
    proc.wait_for_output(r'bridge ready', timeout=30)
    demand = '/hail/sim/pack_current_demand'

    def subscriptions():
        try:
            return dict(rclpy_node.get_subscriber_names_and_types_by_node('hail_bridge', '/hail'))
        except Exception:  # noqa: BLE001 - not discovered yet
            return {}
    subs = spin_until(rclpy_node, lambda: demand in subscriptions() and subscriptions(), 10,
                      'the bridge node with its demand subscription')
    assert subs[demand] == ['sensor_msgs/msg/BatteryState'], subs
    assert '_hail_bridge_io' not in rclpy_node.get_node_names()
    sim = Sim(rclpy_node)
    spin_until(rclpy_node, lambda: sim.pub.subscription_count() > 0, 10, 'bridge subscription')
    for _ in range(20):
        sim.exchange(111.0)
    proc.send_signal(signal.SIGINT)
    info = exit_info(proc, emu)
    assert info['demands'] == 20 and info['demand_takes'] == {'pump': 20, 'executor': 0}


def test_configure_failure_is_reported_and_safe(emu, node_process, tmp_path):
    emu.control('EMUL:FAULT:DROP daq')                   # the DAQ cannot be reached
    proc = node_process(bridge_args(emu, '-p', 'auto_start:=true'), name='bridge')
    info = exit_info(proc, emu)
    assert 'refused' in info['configure_error'] and 'configure failed' in info['why']
    assert proc.wait_exit(15) == 1
    assert emu.load_state()[0] is False


def test_exception_in_the_demand_path_exits_with_the_load_off(emu, node_process, rclpy_node, ros_env):
    # the test hook is an environment variable, not a parameter of the production bridge
    env = {**ros_env, 'HAIL_TEST_BRIDGE_RAISE_AFTER_DEMANDS': '3'}
    proc = node_process(bridge_args(emu, '-p', 'auto_start:=true'), name='bridge', env=env)
    proc.wait_for_output(r'bridge ready', timeout=30)
    sim = Sim(rclpy_node)
    spin_until(rclpy_node, lambda: sim.pub.subscription_count() > 0, 10, 'bridge subscription')
    assert emu.load_state()[0] is True
    for _ in range(2):
        fb = sim.exchange(111.0)
        assert fb.health == r.PackHealth.GOOD and fb.load_on
    sim.pub.publish(r.PackCurrentDemand(sim.t_ns, 111.0))
    info = exit_info(proc, emu)
    assert proc.wait_exit(15) == 1
    assert 'RuntimeError: test hook' in info['why'] and info['safe_state_problems'] == []
    assert emu.load_state()[0] is False
    assert emu.control('EMUL:SUPP?').startswith('0,')


def test_a_bad_manifest_is_named_and_the_load_never_turns_on(emu, node_process, tmp_path):
    bad = tmp_path / 'manifest.json'
    bad.write_text('{"schema_version": 1, "run_id": "x"}')
    result = tmp_path / 'result.json'
    proc = node_process([sys.executable, '-m', 'hail_hw_bridge.bridge_node', '--ros-args',
                         '-p', f'manifest:={bad}', '-p', f'emulator_endpoints:={emu.ready_file}',
                         '-p', f'result_file:={result}', '-p', 'auto_start:=true'], name='bridge')
    assert proc.wait_exit(30) == 1
    info = json.loads(result.read_text())
    assert 'invalid configuration' in info['configure_error'] and 'timing: missing value' in info['why']
    assert emu.load_state()[0] is False
