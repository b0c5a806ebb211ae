"""The harness itself: processes stop by PID, crashes leave no shared memory, traffic stays local."""

import json
import os
import signal
import sys
from pathlib import Path

import pytest
from harness import NodeProcess, fastdds_shm_entries, python_module, spin_until

from hail_msgs_py import records as r
from hail_msgs_py.ros import RecordPublisher


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_signals_are_a_clean_exit_by_pid(rclpy_node, node_process, sig):
    echo = node_process(python_module('hail_msgs_py.echo', 'clock'))
    pub = RecordPublisher(rclpy_node, 'clock')
    spin_until(rclpy_node, lambda: pub.subscription_count() > 0, 20, 'echo to subscribe')
    echo.send_signal(sig)
    assert echo.wait_exit(10) == 0, echo.output_tail()
    assert not _alive(echo.pid)


def test_killed_node_leaves_no_shared_memory(rclpy_node, node_process):
    echo = node_process(python_module('hail_msgs_py.echo', 'clock'))
    pub = RecordPublisher(rclpy_node, 'clock')
    spin_until(rclpy_node, lambda: pub.subscription_count() > 0, 20, 'echo to subscribe')
    own = fastdds_shm_entries()
    echo.kill()
    assert not _alive(echo.pid)
    # everything Fast DDS left for the killed process is gone; live participants (ours) remain
    leftover = fastdds_shm_entries() - own
    assert not leftover, leftover
    pub.publish(r.ClockTick(1))  # this process's participant still works after the clean-up


def test_dds_traffic_stays_on_loopback(rclpy_node, node_process, tmp_path):
    """A private capture around a two-process exchange: RTPS seen on lo, none leaving elsewhere."""
    report = tmp_path / 'guard.json'
    guard = NodeProcess([sys.executable, str(Path(__file__).parent / 'loopback_guard.py'), str(report)],
                        dict(os.environ), name='guard').start()
    status = guard.wait_for_output(r'^(ready|unavailable.*)$', timeout=30).group(1)
    if status != 'ready':
        guard.stop()
        pytest.skip(f'packet capture not permitted here ({status})')
    try:
        echo = node_process(python_module('hail_msgs_py.echo', 'clock', '--count', '5'))
        pub = RecordPublisher(rclpy_node, 'clock')
        spin_until(rclpy_node, lambda: pub.subscription_count() > 0, 20, 'echo to subscribe')
        for i in range(5):
            pub.publish(r.ClockTick(i))
        assert echo.wait_exit(20) == 0
    finally:
        guard.stop()
    result = json.loads(report.read_text())
    assert result['loopback_rtps'] > 10, 'the capture saw no DDS traffic at all: it is not working'
    assert result['outgoing_rtps'] == {}
