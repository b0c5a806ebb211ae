"""The bridge's raw-CDR fast path against rclpy's serialization and the contract's converters."""

from __future__ import annotations

import math

import pytest

from hail_hw_bridge import cdr
from hail_msgs_py import contract, convert
from hail_msgs_py import records as r


@pytest.mark.parametrize('fb', [
    r.PackFeedback(1_234_567_890_123, 27.345678, 111.5, 25.25, r.PackHealth.GOOD, True),
    r.PackFeedback(0, 19.0, -333.0, 44.9, r.PackHealth.OVERHEAT, True),
    r.PackFeedback(5_000_000, math.nan, 0.0, math.nan, r.PackHealth.WATCHDOG_TIMER_EXPIRE, False),
])
def test_feedback_bytes_match_rclpy_and_decode_to_the_record(fb):
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import BatteryState

    spec = contract.TOPICS['pack_feedback']
    raw = cdr.encode_feedback(fb.stamp_ns, fb.voltage_v, fb.current_a, fb.temperature_c,
                              int(fb.health), fb.load_on)
    ref = serialize_message(convert.to_msg(spec, fb))
    assert len(raw) == len(ref) == 81
    # byte-identical except rclpy's uninitialised padding (after the frame id and location)
    pad = {4 + 22, 4 + 23, 4 + 69, 4 + 70, 4 + 71}
    assert [b for i, b in enumerate(raw) if i not in pad] == \
           [b for i, b in enumerate(ref) if i not in pad]
    back = convert.from_msg(spec, deserialize_message(raw, BatteryState))
    stamp, _v, _i, _t, status, health = cdr.decode_battery_loop(raw)
    assert (stamp, health) == (fb.stamp_ns, int(fb.health))
    assert (status == cdr.STATUS_NOT_CHARGING) == (not fb.load_on)
    f32 = lambda x: float(__import__('numpy').float32(x))  # noqa: E731
    assert back.stamp_ns == fb.stamp_ns and back.health == fb.health and back.load_on == fb.load_on
    for a, b in ((back.voltage_v, fb.voltage_v), (back.current_a, fb.current_a),
                 (back.temperature_c, fb.temperature_c)):
        assert (math.isnan(a) and math.isnan(b)) or a == f32(b)


@pytest.mark.parametrize('frame', ['sim', '', 'a-much-longer-frame-id'])
def test_demand_decode_matches_converter(frame):
    from rclpy.serialization import serialize_message

    spec = contract.TOPICS['pack_current_demand']
    d = r.PackCurrentDemand(987_654_321_000, 123.25, 27.5)
    msg = convert.to_msg(spec, d)
    msg.header.frame_id = frame
    got = cdr.decode_demand(serialize_message(msg))
    assert got == convert.from_msg(spec, msg) == d
    with pytest.raises(ValueError, match='too short'):
        cdr.decode_demand(b'\x00\x01\x00\x00' + bytes(10))


def test_demand_encoder_matches_rclpy_bytes():
    from rclpy.serialization import serialize_message

    spec = contract.TOPICS['pack_current_demand']
    for d in (r.PackCurrentDemand(3_000_000_007, 150.5, 27.25), r.PackCurrentDemand(0, -40.0)):
        raw = cdr.encode_demand(d.stamp_ns, d.current_a, d.twin_voltage_v)
        ref = serialize_message(convert.to_msg(spec, d))
        pad = {65, 66, 67}          # rclpy's padding after the location string's NUL
        assert len(raw) == len(ref)
        assert [b for i, b in enumerate(raw) if i not in pad] == \
               [b for i, b in enumerate(ref) if i not in pad]
        assert cdr.decode_demand(raw) == d or math.isnan(d.twin_voltage_v)
        assert cdr.decode_demand(raw).current_a == d.current_a
