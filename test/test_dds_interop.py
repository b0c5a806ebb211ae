"""A plain DDS client (Cyclone DDS, no ROS) reads a running trial: examples/cyclonedds_pack_state.py
against the sim node. Both stay on loopback (the session's loopback guard checks it)."""

import json
import signal
import sys
from pathlib import Path

import pytest
from harness import sim_result, start_sim, wait_until

pytest.importorskip('cyclonedds')
EXAMPLE = Path(__file__).resolve().parents[1] / 'examples' / 'cyclonedds_pack_state.py'


def test_cyclonedds_subscriber_receives_pack_state(node_process, tmp_path):
    client = node_process([sys.executable, str(EXAMPLE), '--seconds', '120'], name='cyclonedds-client')
    # the sim waits for one reader of its pack state (the Cyclone reader), then runs as fast as it goes
    sim = start_sim(node_process, tmp_path, 'uuv_lwv_3kt_demo', 'min_state_subscribers:=1',
                    'start_timeout_s:=60.0', fidelity='averaged', duration_s=5.0)
    assert sim.wait_exit(120) == 0, sim.output_tail()
    result = sim_result(sim, 5)
    final_ns = round(result['sim_time_s'] * 1e9)

    def samples():
        return [json.loads(line) for line in client.output().splitlines() if line.startswith('{')]

    wait_until(lambda: any(s['stamp_ns'] == final_ns for s in samples()), 20, 'the last pack state')
    client.send_signal(signal.SIGINT)
    assert client.wait_exit(20) == 0, client.output_tail()
    got = samples()
    stamps = [s['stamp_ns'] for s in got]
    # 50 Hz telemetry over 5 s of sim time, every sample (reliable reader, deep history)
    assert len(got) >= 250 and stamps == sorted(stamps) and stamps[-1] == final_ns
    last = got[-1]
    assert last['frame_id'] == 'sim'
    assert last['percentage'] == pytest.approx(result['soc'], abs=1e-6)  # float32
    assert last['current'] < -1.0  # BatteryState: discharging is negative
    assert 20.0 < last['voltage'] < 35.0  # the LWV pack (7 series cells) at SOC 0.85
    assert last['capacity'] > last['charge'] > 0.0
