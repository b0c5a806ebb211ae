"""The trial recorder: segmented rosbag2 MCAP bags that survive the recorder being killed."""

import glob
import signal

import pytest
import yaml
from harness import python_module, spin_for, spin_until, wait_until
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import serialize_message

from hail_msgs_py import contract, convert
from hail_msgs_py import records as r
from hail_msgs_py.ros import RecordPublisher, create_record_subscription
from hail_supervisor.bag import SegmentedBagWriter, bag_custom_data, read_bag

DEMAND = contract.TOPICS['pack_current_demand']
DEMAND_NAME = DEMAND.full_name()  # as the recorder writes it: /hail/sim/pack_current_demand


def _demand_cdr(i):
    return serialize_message(convert.to_msg(DEMAND, r.PackCurrentDemand(i * 1_000_000, 0.5 * i, 27.0)))


def test_segments_close_into_a_valid_multi_file_bag(tmp_path):
    now = [0.0]
    w = SegmentedBagWriter(tmp_path / 'bag', segment_s=1.0, custom_data={'trial': 'x'}, clock=lambda: now[0])
    w.add_topic(DEMAND_NAME, DEMAND.msg_type)
    for i in range(25):
        now[0] = 0.1 * i
        w.write(DEMAND_NAME, 10_000 + i, _demand_cdr(i))
    # 2.4 s of writes with 1 s segments: two closed segments readable before close()
    assert w.segments_closed == 2
    before = [m[3].current for m in read_bag(tmp_path / 'bag')]
    assert before == [-0.5 * i for i in range(20)]
    w.close()
    got = list(read_bag(tmp_path / 'bag'))
    assert len(got) == 25 and w.segments_closed == 3
    assert [t for _, _, t, _ in got] == [10_000 + i for i in range(25)]
    assert bag_custom_data(tmp_path / 'bag') == {'trial': 'x'}
    meta = yaml.safe_load((tmp_path / 'bag' / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['message_count'] == 25 and len(meta['relative_file_paths']) == 3
    assert meta['topics_with_message_count'][0]['message_count'] == 25
    # the independent MCAP decoder agrees
    oracle = []
    for f in sorted(glob.glob(str(tmp_path / 'bag' / '*.mcap'))):
        with open(f, 'rb') as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            oracle += [msg.current for _, _, _, msg in reader.iter_decoded_messages()]
    assert sorted(oracle) == sorted(-0.5 * i for i in range(25))


def test_bag_writer_refuses_to_overwrite_and_empty_bag_is_valid(tmp_path):
    with SegmentedBagWriter(tmp_path / 'empty') as w:
        w.add_topic(DEMAND_NAME, DEMAND.msg_type)
    assert list(read_bag(tmp_path / 'empty')) == []
    with pytest.raises(FileExistsError, match='refusing to overwrite'):
        SegmentedBagWriter(tmp_path / 'empty')
    with pytest.raises(ValueError):
        SegmentedBagWriter(tmp_path / 'x', segment_s=0)


def _start_recorder(node_process, tmp_path, segment_s, extra=()):
    custom = tmp_path / 'trial_info.yaml'
    custom.write_text(yaml.safe_dump({'trial': {'vehicle': 'uuv_lwv', 'speed_kt': 3}, 'note': 'test'}))
    return node_process(python_module(
        'hail_supervisor.recorder_node', '--ros-args', '-p', f'bag_path:={tmp_path / "bag"}',
        '-p', f'segment_s:={segment_s}', '-p', f'custom_data_file:={custom}', *extra), name='recorder')


def _recorded_counts(node, received):
    """Latest per-topic counts from the recorder's /diagnostics."""
    def cb(rep):
        for e in rep.entries:
            if e.name.startswith(contract.RECORDER_NODE):
                received.update({k: int(v) for k, v in e.values if v.isdigit()})
    return create_record_subscription(node, 'diagnostics', cb)


def test_recorder_node_records_every_message_and_metadata(rclpy_node, node_process, tmp_path):
    rec = _start_recorder(node_process, tmp_path, 30.0)
    pubs = {k: RecordPublisher(rclpy_node, k) for k in ('pack_current_demand', 'pack_feedback', 'events')}
    counts = {}
    _recorded_counts(rclpy_node, counts)
    spin_until(rclpy_node, lambda: all(p.subscription_count() for p in pubs.values()), 20, 'recorder subs')
    n, batch = 200, 50  # bursts of 50, as a loop publishing at its period would send them
    fb_name = contract.TOPICS['pack_feedback'].full_name()
    for start in range(0, n, batch):
        for i in range(start, start + batch):
            pubs['pack_current_demand'].publish(r.PackCurrentDemand(i * 1_000_000, 0.01 * i, 27.0))
            pubs['pack_feedback'].publish(r.PackFeedback(i * 1_000_000, 26.9, 0.01 * i, 25.0))
        spin_until(rclpy_node, lambda e=start + batch: counts.get(DEMAND_NAME, 0) >= e
                   and counts.get(fb_name, 0) >= e, 30, 'recorder to count every message')
    pubs['events'].publish(r.DiagnosticsReport(5, (r.StatusEntry(r.Level.ERROR, 'limit.soc', 'SOC 0.2'),)))
    spin_until(rclpy_node, lambda: counts.get('/hail/supervisor/events', 0) >= 1, 30, 'event recorded')
    assert rec.stop() == 0
    msgs = list(read_bag(tmp_path / 'bag'))
    demands = [convert.from_msg(DEMAND, m) for t, _, _, m in msgs if t == DEMAND_NAME]
    assert [d.stamp_ns for d in demands] == [i * 1_000_000 for i in range(n)]
    assert demands[-1].current_a == pytest.approx(0.01 * (n - 1), rel=1e-6)
    events = [convert.from_msg('events', m) for t, _, _, m in msgs if t == '/hail/supervisor/events']
    assert events[0].entries[0].message == 'SOC 0.2'
    custom = bag_custom_data(tmp_path / 'bag')
    assert custom['note'] == 'test' and yaml.safe_load(custom['trial'])['speed_kt'] == 3
    assert custom['hail.software_version'] == '0.1.0'
    assert 'bag closed' in rec.output()


def test_killed_recorder_leaves_a_readable_bag_up_to_the_last_segment(rclpy_node, node_process, tmp_path):
    rec = _start_recorder(node_process, tmp_path, 0.3)
    pub = RecordPublisher(rclpy_node, 'pack_current_demand')
    spin_until(rclpy_node, lambda: pub.subscription_count() > 0, 20, 'recorder subscription')
    sent = 0

    def publish_until_two_segments():
        nonlocal sent
        pub.publish(r.PackCurrentDemand(sent * 1_000_000, 1.0 + sent, 27.0))
        sent += 1
        return sum('segment' in ln and 'closed' in ln for ln in rec.lines) >= 2
    wait_until(publish_until_two_segments, 30, 'two closed segments', interval=0.005)
    assert rec.kill() == -signal.SIGKILL
    got = [convert.from_msg(DEMAND, m) for t, _, _, m in read_bag(tmp_path / 'bag') if t == DEMAND_NAME]
    assert len(got) >= 2, 'nothing readable after the kill'
    # what is there is exactly the beginning of what was sent, in order, nothing corrupted
    assert [g.stamp_ns for g in got] == [i * 1_000_000 for i in range(len(got))]
    assert [g.current_a for g in got] == pytest.approx([1.0 + i for i in range(len(got))])
    assert len(got) <= sent


def test_lockstep_sim_waits_for_a_starved_recorder(rclpy_node, node_process, tmp_path):
    """A stopped (starved) recorder holds a lockstep HAIL run back at most recorder_lead_periods
    ahead of what it has written; resumed, the run completes and the bag holds every exchange.
    One that stays silent ends the run, named, instead of losing the bag's data."""
    from test_sim_node import BridgePeer, result_of, sim_node
    rec = _start_recorder(node_process, tmp_path, 30.0)
    bridge = BridgePeer(rclpy_node)
    lead = 50
    sim = sim_node(node_process, tmp_path, f'recorder_lead_periods:={lead}', 'recorder_timeout_s:=30.0',
                   'min_state_subscribers:=1', 'min_demand_subscribers:=2', bench='emulated', duration_s=10.0)
    spin_until(rclpy_node, lambda: len(bridge.demands) >= 200, 60, 'the loop to run')
    rec.send_signal(signal.SIGSTOP)
    try:
        spin_for(rclpy_node, 0.5)       # what was in flight
        held = len(bridge.demands)
        spin_for(rclpy_node, 2.0)
        # at most one lead beyond what the recorder had written when it stopped
        assert len(bridge.demands) - held <= lead
        assert sim.poll() is None
    finally:
        rec.send_signal(signal.SIGCONT)
    spin_until(rclpy_node, lambda: sim.poll() is not None, 120, 'the run to finish')
    res = result_of(sim, 5)
    assert res['exit_code'] == 0 and res['periods'] == 1000 and res['recorder_waits'] > 0
    assert rec.stop() == 0
    demands = [m for t, _, _, m in read_bag(tmp_path / 'bag') if t == DEMAND_NAME]
    assert len(demands) == 1000
    # a recorder that stays away: the run ends with the reason, not with a bag full of holes
    (tmp_path / 'b').mkdir()
    rec2 = _start_recorder(node_process, tmp_path / 'b', 30.0)
    sim2 = sim_node(node_process, tmp_path, f'recorder_lead_periods:={lead}', 'recorder_timeout_s:=2.0',
                    'min_state_subscribers:=1', 'min_demand_subscribers:=2', name='sim_recorder_lost',
                    bench='emulated')
    spin_until(rclpy_node, lambda: len(bridge.demands) >= 1200, 60, 'the second run to start')
    rec2.send_signal(signal.SIGSTOP)
    try:
        spin_until(rclpy_node, lambda: sim2.poll() is not None, 30, 'the run to give up')
    finally:
        rec2.send_signal(signal.SIGCONT)
    res = result_of(sim2, 5)
    assert res['exit_code'] == 3 and res['reason'].startswith('recorder lost'), res['reason']
