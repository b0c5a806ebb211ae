"""BK Precision 8500 / ITECH IT8500 binary protocol over pyserial.

Frames are 26 bytes: ``0xAA``, address, command, 22 data bytes, checksum (the sum of bytes 0-24
& 0xFF). Integers are little-endian. Writes are answered by a status frame (command ``0x12``);
reads by a frame with the same command byte. There is no combined set-and-measure: each is a
round trip (about 54 ms per query at 9600 baud on a real unit).
"""

from __future__ import annotations

import struct

from ..errors import ConfigurationError, InstrumentReportedError, ProtocolError
from ..interfaces import DCLoad, LimitReadback, LoadLimits, Measurement
from ..transport import ByteTransport
from .scpi import safe_call

FRAME_LEN = 26
START = 0xAA

CMD_STATUS = 0x12
CMD_REMOTE = 0x20
CMD_INPUT = 0x21
CMD_SET_MAX_V = 0x22
CMD_GET_MAX_V = 0x23
CMD_SET_MAX_I = 0x24
CMD_GET_MAX_I = 0x25
CMD_SET_MAX_P = 0x26
CMD_GET_MAX_P = 0x27
CMD_SET_MODE = 0x28
CMD_GET_MODE = 0x29
CMD_SET_CC = 0x2A
CMD_GET_CC = 0x2B
CMD_SET_MIN_V = 0x4E   # battery-test minimum voltage
CMD_GET_MIN_V = 0x4F
CMD_READ_INPUT = 0x5F
CMD_PRODUCT_INFO = 0x6A

STATUS_OK = 0x80
STATUS_TEXT = {
    0x80: 'command successful',
    0x90: 'checksum incorrect',
    0xA0: 'parameter incorrect',
    0xB0: 'unrecognized command',
    0xC0: 'invalid command',
}
MODE_CC = 0

# operation state register (byte 15 of the 0x5F reply)
OP_REMOTE = 0x04
OP_INPUT_ON = 0x08
# demand state register (bytes 16-17)
DS_REVERSED = 0x0001
DS_OVER_VOLTAGE = 0x0002
DS_OVER_CURRENT = 0x0004
DS_OVER_POWER = 0x0008
DS_OVER_TEMPERATURE = 0x0010


def checksum(data: bytes) -> int:
    return sum(data[:25]) & 0xFF


def build_frame(address: int, command: int, data: bytes = b'') -> bytes:
    if len(data) > 22:
        raise ValueError('BK8500 frame data is at most 22 bytes')
    body = bytes([START, address & 0xFF, command & 0xFF]) + data.ljust(22, b'\x00')
    return body + bytes([checksum(body)])


def parse_frame(frame: bytes, resource: str = 'bk8500') -> tuple[int, int, bytes]:
    """Check a frame; returns (address, command, 22 data bytes)."""
    if len(frame) != FRAME_LEN:
        raise ProtocolError(f'{resource}: frame of {len(frame)} bytes, expected 26: {frame!r}')
    if frame[0] != START:
        raise ProtocolError(f'{resource}: frame starts with 0x{frame[0]:02X}, expected 0xAA')
    if checksum(frame) != frame[25]:
        raise ProtocolError(f'{resource}: bad checksum 0x{frame[25]:02X}, expected '
                            f'0x{checksum(frame):02X} in {frame.hex()}')
    return frame[1], frame[2], frame[3:25]


def u32(value: int) -> bytes:
    if not 0 <= value <= 0xFFFFFFFF:
        raise ValueError(f'{value} does not fit an unsigned 32-bit field')
    return struct.pack('<I', value)


def amps_to_units(a: float) -> int:
    return int(round(a * 10000.0))    # 0.1 mA


def volts_to_units(v: float) -> int:
    return int(round(v * 1000.0))     # 1 mV


class BK8500Load(DCLoad):
    """The binary-protocol load. ``transport`` is normally a :class:`SerialTransport`."""

    def __init__(self, transport: ByteTransport, *, address: int = 0, name: str = 'load'):
        self.transport = transport
        self.address = address
        self.name = name
        self.idn = ''
        self.last_state = 0
        self.last_demand = 0

    @property
    def resource(self) -> str:
        return self.transport.resource

    def _exchange(self, command: int, data: bytes = b'') -> bytes:
        self.transport.write(build_frame(self.address, command, data))
        reply = self.transport.read_exact(FRAME_LEN)
        addr, cmd, payload = parse_frame(reply, self.resource)
        if cmd == CMD_STATUS and command != CMD_STATUS:
            status = payload[0]
            if status != STATUS_OK:
                raise InstrumentReportedError(
                    f'{self.resource}: command 0x{command:02X} answered status 0x{status:02X} '
                    f'({STATUS_TEXT.get(status, "unknown status")})', [(status, STATUS_TEXT.get(
                        status, 'unknown'))])
        elif cmd != command:
            raise ProtocolError(f'{self.resource}: command 0x{command:02X} answered by frame '
                                f'for command 0x{cmd:02X}')
        return payload

    def _write(self, command: int, data: bytes = b'') -> None:
        payload = self._exchange(command, data)
        # a write must be answered by a status frame; _exchange checked its code
        del payload

    def _read_u32(self, command: int) -> int:
        return struct.unpack_from('<I', self._exchange(command))[0]

    def identify(self) -> str:
        payload = self._exchange(CMD_PRODUCT_INFO)
        model = payload[0:5].split(b'\x00')[0].decode('ascii', 'replace')
        version = payload[5:7]
        serial = payload[7:17].split(b'\x00')[0].decode('ascii', 'replace')
        self.idn = f'BK,{model},{serial},{version[1]}.{version[0]:02d}'
        if not model.startswith(('85', '87', 'IT85')):
            raise ConfigurationError(f'{self.resource}: product info names model {model!r}, '
                                     f'not an 8500-family load')
        return self.idn

    def configure(self, limits: LoadLimits) -> LimitReadback:
        self._write(CMD_REMOTE, b'\x01')
        self._write(CMD_SET_CC, u32(0))
        self._write(CMD_INPUT, b'\x00')
        self._write(CMD_SET_MODE, bytes([MODE_CC]))
        mode = self._exchange(CMD_GET_MODE)[0]
        if mode != MODE_CC:
            raise ConfigurationError(f'{self.resource}: mode reads back {mode}, expected 0 (CC)')
        back = LimitReadback()
        if limits.current_protection_a is not None:
            units = amps_to_units(limits.current_protection_a)
            self._write(CMD_SET_MAX_I, u32(units))
            got = self._read_u32(CMD_GET_MAX_I)
            back.values['current_protection_a'] = got / 10000.0
            if got != units:
                raise ConfigurationError(f'{self.resource}: current_protection_a reads back '
                                         f'{got / 10000.0:g} after setting '
                                         f'{limits.current_protection_a:g}')
        if limits.overvoltage_v is not None:
            units = volts_to_units(limits.overvoltage_v)
            self._write(CMD_SET_MAX_V, u32(units))
            got = self._read_u32(CMD_GET_MAX_V)
            back.values['overvoltage_v'] = got / 1000.0
            if got != units:
                raise ConfigurationError(f'{self.resource}: overvoltage_v reads back '
                                         f'{got / 1000.0:g} after setting {limits.overvoltage_v:g}')
        if limits.undervoltage_v is not None:
            units = volts_to_units(limits.undervoltage_v)
            self._write(CMD_SET_MIN_V, u32(units))
            got = self._read_u32(CMD_GET_MIN_V)
            back.values['undervoltage_v'] = got / 1000.0
            if got != units:
                raise ConfigurationError(f'{self.resource}: undervoltage_v reads back '
                                         f'{got / 1000.0:g} after setting '
                                         f'{limits.undervoltage_v:g}')
        return back

    def set_current(self, current_a: float) -> None:
        self._write(CMD_SET_CC, u32(amps_to_units(max(0.0, current_a))))

    def current_setpoint(self) -> float:
        return self._read_u32(CMD_GET_CC) / 10000.0

    def set_input(self, on: bool) -> None:
        self._write(CMD_INPUT, b'\x01' if on else b'\x00')

    def read_input(self) -> tuple[Measurement, int, int]:
        payload = self._exchange(CMD_READ_INPUT)
        mv, i_units, _mw = struct.unpack_from('<III', payload, 0)
        state = payload[12]
        demand = struct.unpack_from('<H', payload, 13)[0]
        self.last_state, self.last_demand = state, demand
        return Measurement(mv / 1000.0, i_units / 10000.0), state, demand

    def input_state(self) -> bool:
        return bool(self.read_input()[1] & OP_INPUT_ON)

    def measure(self) -> Measurement:
        return self.read_input()[0]

    def drain_errors(self) -> list[tuple[int, str]]:
        """The 8500 has no error queue; protection flags of the demand register stand in."""
        self.read_input()
        d = self.last_demand
        out = []
        for bit, text in ((DS_REVERSED, 'reversed voltage'), (DS_OVER_VOLTAGE, 'over voltage'),
                          (DS_OVER_CURRENT, 'over current'), (DS_OVER_POWER, 'over power'),
                          (DS_OVER_TEMPERATURE, 'over temperature')):
            if d & bit:
                out.append((bit, text))
        return out

    def safe_state(self) -> list[str]:
        problems: list[str] = []
        safe_call(problems, 'current 0', self._write, CMD_SET_CC, u32(0))
        safe_call(problems, 'input off', self._write, CMD_INPUT, b'\x00')
        return problems

    def close(self) -> None:
        self.transport.close()
