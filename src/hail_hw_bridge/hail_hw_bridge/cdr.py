"""Fast path for the two loop messages (sensor_msgs/BatteryState) as raw CDR bytes.

rclpy builds a Python message object for every take and every publish: about 60 us each way on
the development host, a third of the bridge's CPU per period at 1 kHz. The loop messages have a
fixed layout, so the bridge reads the demand's stamp/current/voltage straight from the serialized
bytes and writes its feedback as bytes, with exactly the field mapping of
:mod:`hail_msgs_py.convert` (current sign flipped on the wire, NaN for the unused floats,
technology LION, present). ``test/test_bridge_cdr.py`` checks both against rclpy's own
serialization and the contract's converters.

Layout (XCDR1, after the 4-byte encapsulation header): stamp.sec i32, stamp.nanosec u32,
frame_id (u32 length incl. NUL, bytes, pad to 4), 7 x float32 (voltage, temperature, current,
charge, capacity, design_capacity, percentage), 4 x u8 (status, health, technology, present),
cell_voltage (u32 count + float32s), cell_temperature (same), location, serial_number (strings).
"""

from __future__ import annotations

import struct

NAN = float('nan')
STATUS_CHARGING, STATUS_DISCHARGING, STATUS_NOT_CHARGING = 1, 2, 3
TECHNOLOGY_LION = 2

_LE_HEADER = b'\x00\x01\x00\x00'


def _status(current_a: float, load_on: bool) -> int:
    if not load_on:
        return STATUS_NOT_CHARGING
    return STATUS_CHARGING if current_a < 0 else STATUS_DISCHARGING


def decode_battery_loop(raw: bytes) -> tuple[int, float, float, float, int, int]:
    """(stamp_ns, voltage, current as on the wire (negative = discharge), temperature,
    power_supply_status, power_supply_health)."""
    if len(raw) < 4 + 12 + 32:
        raise ValueError(f'BatteryState CDR too short: {len(raw)} bytes')
    e = '<' if raw[1] == 1 else '>'
    sec, nsec, flen = struct.unpack_from(e + 'iII', raw, 4)
    off = 12 + flen
    off += (-off) % 4
    voltage, temperature, current = struct.unpack_from(e + 'fff', raw, 4 + off)
    status, health = raw[4 + off + 28], raw[4 + off + 29]
    return sec * 1_000_000_000 + nsec, voltage, current, temperature, status, health


def decode_demand(raw: bytes):
    """A PackCurrentDemand record from its serialized BatteryState."""
    from hail_msgs_py.records import PackCurrentDemand

    stamp, voltage, current, _t, _s, _h = decode_battery_loop(raw)
    return PackCurrentDemand(stamp, -float(current), float(voltage))


def _frame(frame: bytes) -> bytes:
    body = struct.pack('<I', len(frame) + 1) + frame + b'\x00'
    return body + b'\x00' * ((-len(body)) % 4)


_FB_FRAME = _frame(b'test_pack')
_DEMAND_FRAME = _frame(b'sim')
# two empty float32 arrays, then two empty strings (length 1: the NUL; the first padded to 4)
_FB_TAIL = struct.pack('<III', 0, 0, 1) + b'\x00' * 4 + struct.pack('<I', 1) + b'\x00'
_FLOATS = struct.Struct('<fffffffBBBB')


def encode_feedback(stamp_ns: int, voltage_v: float, current_a: float, temperature_c: float,
                    health: int, load_on: bool) -> bytes:
    """Serialized BatteryState of a PackFeedback (current_a positive = discharge)."""
    if stamp_ns < 0:
        raise ValueError(f'negative stamp {stamp_ns} ns')
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return b''.join((
        _LE_HEADER, struct.pack('<iI', sec, nsec), _FB_FRAME,
        _FLOATS.pack(voltage_v, temperature_c, -current_a, NAN, NAN, NAN, NAN,
                     _status(current_a, load_on), int(health), TECHNOLOGY_LION, 1),
        _FB_TAIL))


def encode_demand(stamp_ns: int, current_a: float, twin_voltage_v: float = NAN) -> bytes:
    """Serialized BatteryState of a PackCurrentDemand (as convert.py; health left UNKNOWN)."""
    if stamp_ns < 0:
        raise ValueError(f'negative stamp {stamp_ns} ns')
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return b''.join((
        _LE_HEADER, struct.pack('<iI', sec, nsec), _DEMAND_FRAME,
        _FLOATS.pack(twin_voltage_v, NAN, -current_a, NAN, NAN, NAN, NAN,
                     _status(current_a, True), 0, TECHNOLOGY_LION, 1),
        _FB_TAIL))
