"""Every contract message through real rclpy publishers and a subscriber in another process."""

import json
from dataclasses import replace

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
