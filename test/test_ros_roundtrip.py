"""Every contract message through real rclpy publishers and a subscriber in another process."""

import json
import sys
import time
from dataclasses import replace

import pytest

from harness import python_module, spin_until, wait_until
from test_contract import assert_record_close, sample_records

from hail_msgs_py import contract, records as r
from hail_msgs_py.ros import RecordPublisher


def test_each_message_type_round_trips_between_processes(rclpy_node, node_process):
    samples = sample_records()
    echo = node_process(python_module('hail_msgs_py.echo', *samples), name='hail-echo')
    pubs = {k: RecordPublisher(rclpy_node, k) for k in samples}
    spin_until(rclpy_node, lambda: all(p.subscription_count() > 0 for p in pubs.values()),
               timeout=20, what='hail-echo to subscribe to every topic')
    for key, rec in samples.items():
        pubs[key].publish(rec)
    wait_until(lambda: len([ln for ln in echo.lines if ln.startswith('{')]) >= len(samples),
               timeout=20, what='one echoed line per topic')
    got = {}
    for line in echo.lines:
        if line.startswith('{'):
            d = json.loads(line)
            got[d['topic']] = r.record_from_dict(d['record'])
    # a status on /diagnostics gets its node's namespace (rigs of one domain share the topic)
    diag = samples['diagnostics']
    samples['diagnostics'] = replace(diag, entries=tuple(
        replace(e, values=e.values + (('namespace', '/hail'),)) for e in diag.entries))
    for key, rec in samples.items():
        assert_record_close(rec, got[contract.TOPICS[key].full_name()], rel=1e-6)
    assert echo.stop() == 0


def test_float32_fields_round_on_the_wire_as_documented(rclpy_node, node_process):
    # BatteryState voltage/current are float32: 366.123456 V comes back to ~3e-5 V.
    echo = node_process(python_module('hail_msgs_py.echo', 'pack_feedback', '--count', '1'))
    pub = RecordPublisher(rclpy_node, 'pack_feedback')
    spin_until(rclpy_node, lambda: pub.subscription_count() > 0, timeout=20, what='subscriber')
    sent = r.PackFeedback(7, 366.123456789, 101.987654321, 30.0)
    pub.publish(sent)
    assert echo.wait_exit(20) == 0
    rec = r.record_from_dict(json.loads(echo.lines[-1])['record'])
    assert rec.stamp_ns == 7
    assert abs(rec.voltage_v - sent.voltage_v) < 3.1e-5 and rec.voltage_v != sent.voltage_v
    assert abs(rec.current_a - sent.current_a) < 1e-5


LISTEN_PROBE = '''
import os, subprocess, time
from hail_msgs_py.ros import init
init(["probe"])
import rclpy
from std_msgs.msg import String
node = rclpy.create_node("hail_socket_probe")
node.create_publisher(String, "probe", 10)
time.sleep(1.0)
out = subprocess.run(["ss", "-uanp"], capture_output=True, text=True).stdout
print("BOUND", " ".join(l.split()[3] for l in out.splitlines() if f"pid={os.getpid()}," in l))
'''


def test_a_hail_participant_listens_on_loopback_only(node_process, ros_env):
    """#13 finding 12: under LOCALHOST alone Fast DDS bound its discovery and data ports to 0.0.0.0
    (reachable from the machine's other interfaces). The shipped profile binds every RTPS port
    (7400 + 250 domain + 10/11 + 2 participant, RTPS 9.6.1.1) to 127.0.0.1."""
    import shutil
    if shutil.which('ss') is None:
        pytest.skip('no ss (iproute2) to list sockets')
    env = dict(ros_env)
    env.pop('FASTRTPS_DEFAULT_PROFILES_FILE', None)  # as a user's shell has it: HAIL's default
    proc = node_process([sys.executable, '-c', LISTEN_PROBE], name='probe', env=env)
    line = proc.wait_for_output(r'^BOUND (.*)$', 30).group(1)
    bound = [b.rsplit(':', 1) for b in line.split()]
    base = 7400 + 250 * int(ros_env['ROS_DOMAIN_ID'])
    rtps = [(a, int(p)) for a, p in bound if base <= int(p) < base + 250]
    assert rtps, bound  # its discovery and user unicast ports
    assert all(a == '127.0.0.1' for a, _ in rtps), bound


SECURE_PROBE = '''
from hail_msgs_py.ros import init
init(["probe"])
import rclpy
try:
    rclpy.create_node("hail_security_probe")
    print("CREATED")
except Exception as e:
    print("REFUSED", str(e).splitlines()[0])
'''


def test_these_fast_dds_wheels_have_no_dds_security(node_process, ros_env, tmp_path):
    """#13 finding 13, as docs/contract.md "Authority" states it: DDS-Security is not available
    with the pinned wheels (an enforced keystore refuses every node), so nothing on a domain is
    authenticated. Should a future pin bring it, this fails and the docs must change."""
    (tmp_path / 'keystore' / 'enclaves').mkdir(parents=True)
    env = dict(ros_env, ROS_SECURITY_ENABLE='true', ROS_SECURITY_STRATEGY='Enforce',
               ROS_SECURITY_KEYSTORE=str(tmp_path / 'keystore'))
    proc = node_process([sys.executable, '-c', SECURE_PROBE], name='secure-probe', env=env)
    line = proc.wait_for_output(r'^(CREATED|REFUSED .*)$', 60).group(1)
    assert line.startswith('REFUSED') and "doesn't have the security libraries" in line, line


def test_a_late_diagnostics_reader_gets_each_nodes_last_report_only(rclpy_node, node_process):
    """/diagnostics is transient local: a monitor started mid-trial gets a node's state at once. Its
    writer keeps the last report only; with five, a late monitor drew a frame from an older report
    ('running') before it took the newest ('paused') (CI, stop 22)."""
    pub = RecordPublisher(rclpy_node, 'diagnostics')
    for state in ('starting', 'running', 'paused'):
        pub.publish(r.DiagnosticsReport(1, (r.StatusEntry(r.Level.OK, 'hail_sim: loop', state, '',
                                                          (('state', state),)),)))
    echo = node_process(python_module('hail_msgs_py.echo', 'diagnostics'), name='hail-echo-late')
    spin_until(rclpy_node, lambda: pub.subscription_count() > 0, timeout=20, what='the late reader')
    wait_until(lambda: any(ln.startswith('{') for ln in echo.lines), timeout=20, what='the history')
    time.sleep(1.0)  # anything older would have come in the same burst
    got = [json.loads(ln)['record'] for ln in echo.lines if ln.startswith('{')]
    assert [e['message'] for rec in got for e in rec['entries']] == ['paused']
    assert echo.stop() == 0
