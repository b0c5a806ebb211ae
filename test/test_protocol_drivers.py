"""Protocol tests: the exact bytes each driver dialect puts on the wire (scripted transport)."""

from __future__ import annotations

import struct

import pytest

from hail_hw_bridge.drivers import bk8500 as bk
from hail_hw_bridge.drivers.analog import AnalogLoad, AnalogTrims, ScpiDaq, seed_current_upper_limit
from hail_hw_bridge.drivers.scpi import ScpiLink, fmt
from hail_hw_bridge.drivers.scpi_load import ScpiLoad
from hail_hw_bridge.drivers.scpi_supply import ScpiSupply
from hail_hw_bridge.errors import (ConfigurationError, InstrumentReportedError, LinkError,
                                   ProtocolError)
from hail_hw_bridge.interfaces import LoadLimits, SupplyLimits
from hail_hw_bridge.transport import ScriptedTransport, ScriptMismatch

OK = b'0,"No error"\n'


def scpi_load(script, dialect, **kw):
    t = ScriptedTransport(script)
    return t, ScpiLoad(ScpiLink(t), dialect, **kw)


# ------------------------------------------------------------------ SCPI loads: set/measure

SET_AND_MEASURE = {
    'n3300a': b'CURR 1.2340;:MEAS:VOLT?;:MEAS:CURR?\n',
    'dl3000': b':SOUR:CURR:LEV:IMM 1.2340;:MEAS:VOLT?;:MEAS:CURR?\n',
    'sdl1000x': b':SOUR:CURR:LEV:IMM 1.2340;:MEAS:VOLT?;:MEAS:CURR?\n',
    'bk8600': b'CURR 1.2340;:MEAS:VOLT?;:MEAS:CURR?\n',
    'chroma63600': b'CURR:STAT:L1 1.2340;:MEAS:VOLT?;:MEAS:CURR?\n',
}
INPUT = {
    'n3300a': (b'INP ON\n', b'INP OFF\n'),
    'dl3000': (b':SOUR:INP:STAT ON\n', b':SOUR:INP:STAT OFF\n'),
    'sdl1000x': (b':SOUR:INP:STAT ON\n', b':SOUR:INP:STAT OFF\n'),
    'bk8600': (b'INP ON\n', b'INP OFF\n'),
    'chroma63600': (b'LOAD ON\n', b'LOAD OFF\n'),
}
ZERO = {
    'n3300a': b'CURR 0.0000\n', 'dl3000': b':SOUR:CURR:LEV:IMM 0.0000\n',
    'sdl1000x': b':SOUR:CURR:LEV:IMM 0.0000\n', 'bk8600': b'CURR 0.0000\n',
    'chroma63600': b'CURR:STAT:L1 0.0000\n',
}


@pytest.mark.parametrize('dialect', sorted(SET_AND_MEASURE))
def test_set_and_measure_is_one_compound_message(dialect):
    t, load = scpi_load([(SET_AND_MEASURE[dialect], b'19.876500;1.234100\n')], dialect)
    m = load.set_and_measure(1.234)
    assert (m.voltage_v, m.current_a) == (19.8765, 1.2341)
    t.done()


@pytest.mark.parametrize('dialect', sorted(SET_AND_MEASURE))
def test_input_and_safe_state_bytes(dialect):
    on, off = INPUT[dialect]
    query = off.split(b' ')[0] + b'?\n'
    t, load = scpi_load([(on, None), (ZERO[dialect], None), (off, None), (query, b'0\n')],
                        dialect)
    load.set_input(True)
    assert load.safe_state() == []
    t.done()


def test_measure_voltage_only_and_rounding():
    t, load = scpi_load([(b'CURR 0.0005;:MEAS:VOLT?\n', b'+1.99500E+01\n')], 'n3300a',
                        measure_current=False)
    m = load.set_and_measure(0.00049999)   # 4 decimals: 0.1 mA resolution
    assert m.voltage_v == 19.95
    assert m.current_a != m.current_a      # NaN: not measured
    t.done()


def test_fmt_refuses_nan_and_folds_negative_zero():
    assert fmt(-0.00001) == '0.0000'
    with pytest.raises(ValueError):
        fmt(float('nan'))


# ------------------------------------------------------------------ configure sequences

def test_configure_n3300a_exact_sequence():
    script = [
        (b'*CLS\n', None),
        (b'SYST:ERR?\n', OK),
        (b'CURR 0.0000\n', None),
        (b'INP OFF\n', None),
        (b'MODE:CURR\n', None),
        (b'MODE?\n', b'CURR\n'),
        (b'CURR:RANG 6.0000\n', None),
        (b'CURR:RANG?\n', b'6.000000\n'),
        (b'CURR:PROT 6.6000\n', None),
        (b'CURR:PROT?\n', b'6.600000\n'),
        (b'CURR:PROT:STAT ON\n', None),
        (b'SYST:ERR?\n', OK),
    ]
    t, load = scpi_load(script, 'hp6060b')
    back = load.configure(LoadLimits(current_range_a=6.0, current_protection_a=6.6,
                                     undervoltage_v=15.0))
    assert back.values == {'current_range_a': 6.0, 'current_protection_a': 6.6}
    t.done()


def test_configure_dl3000_von_and_vlim():
    script = [
        (b'*CLS\n', None), (b'SYST:ERR?\n', OK),
        (b':SOUR:CURR:LEV:IMM 0.0000\n', None), (b':SOUR:INP:STAT OFF\n', None),
        (b':SOUR:FUNC CURR\n', None), (b':SOUR:FUNC?\n', b'CC\n'),
        (b':SOUR:CURR:RANG 6.0000\n', None), (b':SOUR:CURR:RANG?\n', b'6\n'),
        (b':SOUR:CURR:VON 15.0000\n', None), (b':SOUR:CURR:VON?\n', b'15.000\n'),
        (b':SOUR:CURR:VLIM 21.5000\n', None), (b':SOUR:CURR:VLIM?\n', b'21.5\n'),
        (b'SYST:ERR?\n', OK),
    ]
    t, load = scpi_load(script, 'dl3000')
    back = load.configure(LoadLimits(current_range_a=6.0, undervoltage_v=15.0,
                                     overvoltage_v=21.5))
    assert back.values == {'current_range_a': 6.0, 'undervoltage_v': 15.0, 'overvoltage_v': 21.5}
    t.done()


def test_configure_bk8600_goes_remote_first():
    script = [
        (b'SYST:REM\n', None), (b'*CLS\n', None), (b'SYST:ERR?\n', OK),
        (b'CURR 0.0000\n', None), (b'INP OFF\n', None),
        (b'FUNC CURR\n', None), (b'FUNC?\n', b'CURR\n'),
        (b'CURR:PROT 6.0000\n', None), (b'CURR:PROT?\n', b'6.0\n'),
        (b'CURR:PROT:STAT ON\n', None),
        (b'VOLT:ON 15.0000\n', None), (b'VOLT:ON?\n', b'15.0\n'),
        (b'SYST:ERR?\n', OK),
    ]
    t, load = scpi_load(script, 'bk8600')
    load.configure(LoadLimits(current_range_a=6.0, current_protection_a=6.0, undervoltage_v=15.0))
    t.done()


def test_configure_chroma_selects_channel_and_low_range_mode():
    script = [
        (b'CHAN 2\n', None), (b'*CLS\n', None), (b'SYST:ERR?\n', OK),
        (b'CURR:STAT:L1 0.0000\n', None), (b'LOAD OFF\n', None),
        (b'MODE CCL\n', None), (b'MODE?\n', b'CCL\n'),
        (b'CONF:VOLT:ON 15.0000\n', None), (b'CONF:VOLT:ON?\n', b'15\n'),
        (b'SYST:ERR?\n', OK),
    ]
    t, load = scpi_load(script, 'chroma63600', channel=2)
    load.configure(LoadLimits(current_range_a=6.0, undervoltage_v=15.0))
    t.done()


def test_configure_sdl_protection_and_analog_enable():
    script = [
        (b'*CLS\n', None), (b'SYST:ERR?\n', OK),
        (b':SOUR:CURR:LEV:IMM 0.0000\n', None), (b':SOUR:INP:STAT OFF\n', None),
        (b':SOUR:FUNC CURR\n', None), (b':SOUR:FUNC?\n', b'CURRENT\n'),
        (b':SOUR:CURR:IRANG 30.0000\n', None), (b':SOUR:CURR:IRANG?\n', b'30\n'),
        (b':SOUR:CURR:PROT:LEV 25.0000\n', None), (b':SOUR:CURR:PROT:LEV?\n', b'25\n'),
        (b':SOUR:CURR:PROT:STAT ON\n', None),
        (b'SYST:ERR?\n', OK),
        (b':SOUR:EXT:INPUT:STAT ON\n', None), (b'SYST:ERR?\n', OK),
    ]
    t, load = scpi_load(script, 'sdl1000x')
    load.configure(LoadLimits(current_range_a=30.0, current_protection_a=25.0))
    load.enable_analog()
    t.done()


def test_limit_readback_mismatch_names_the_limit():
    script = [
        (b'*CLS\n', None), (b'SYST:ERR?\n', OK), (b'CURR 0.0000\n', None), (b'INP OFF\n', None),
        (b'MODE:CURR\n', None), (b'MODE?\n', b'CURR\n'),
        (b'CURR:RANG 6.0000\n', None), (b'CURR:RANG?\n', b'6\n'),
        (b'CURR:PROT 6.6000\n', None), (b'CURR:PROT?\n', b'60.0\n'),
    ]
    t, load = scpi_load(script, 'n3300a')
    with pytest.raises(ConfigurationError, match=r'current_protection_a reads back 60 after '
                                                 r'setting 6\.6'):
        load.configure(LoadLimits(current_range_a=6.0, current_protection_a=6.6))


def test_wrong_mode_readback_is_a_configuration_error():
    script = [(b'*CLS\n', None), (b'SYST:ERR?\n', OK), (b'CURR 0.0000\n', None),
              (b'INP OFF\n', None), (b'MODE:CURR\n', None), (b'MODE?\n', b'VOLT\n')]
    t, load = scpi_load(script, 'n3300a')
    with pytest.raises(ConfigurationError, match="mode reads back 'VOLT'"):
        load.configure(LoadLimits())


def test_identify_checks_family():
    t, load = scpi_load([(b'*IDN?\n', b'RIGOL TECHNOLOGIES,DL3021,X,1\n')], 'n3300a')
    with pytest.raises(ConfigurationError, match='not a Keysight N3300A'):
        load.identify()
    t, load = scpi_load([(b'*IDN?\n', b'Agilent Technologies,N3303A,0,A.1\n')], 'n3300a')
    assert load.identify().startswith('Agilent')


# ------------------------------------------------------------------ errors and bad replies

def test_drain_errors_reads_until_no_error():
    t, load = scpi_load([(b'SYST:ERR?\n', b'-113,"Undefined header"\n'),
                         (b'SYST:ERR?\n', b'-222,"Data out of range"\n'),
                         (b'SYST:ERR?\n', b'+0,"No error"\n')], 'n3300a')
    assert load.drain_errors() == [(-113, 'Undefined header'), (-222, 'Data out of range')]
    t.done()


def test_configure_raises_reported_errors_with_codes():
    script = [(b'*CLS\n', None), (b'SYST:ERR?\n', OK), (b'CURR 0.0000\n', None),
              (b'INP OFF\n', None), (b'MODE:CURR\n', None), (b'MODE?\n', b'CURR\n'),
              (b'SYST:ERR?\n', b'-222,"Data out of range"\n'), (b'SYST:ERR?\n', OK)]
    t, load = scpi_load(script, 'n3300a')
    with pytest.raises(InstrumentReportedError, match='-222') as ei:
        load.configure(LoadLimits(current_range_a=None))
    assert ei.value.errors == [(-222, 'Data out of range')]


def test_garbage_reply_is_a_protocol_error_naming_the_query():
    t, load = scpi_load([(SET_AND_MEASURE['n3300a'], b'\xff\xfe19.8\n')], 'n3300a')
    with pytest.raises(ProtocolError, match='not ASCII'):
        load.set_and_measure(1.234)
    t, load = scpi_load([(SET_AND_MEASURE['n3300a'], b'19.8;abc\n')], 'n3300a')
    with pytest.raises(ProtocolError, match=r"cannot parse reply '19.8;abc'"):
        load.set_and_measure(1.234)
    t, load = scpi_load([(SET_AND_MEASURE['n3300a'], b'19.8\n')], 'n3300a')
    with pytest.raises(ProtocolError, match='has 1 values, expected 2'):
        load.set_and_measure(1.234)
    t, load = scpi_load([(SET_AND_MEASURE['n3300a'], b'nan;1\n')], 'n3300a')
    with pytest.raises(ProtocolError, match='not finite'):
        load.set_and_measure(1.234)


def test_safe_state_never_raises_and_reports_each_step():
    t, load = scpi_load([(b'CURR 0.0000\n', LinkError('x: reset')),
                         (b'INP OFF\n', LinkError('x: reset'))], 'n3300a')
    problems = load.safe_state()
    assert problems == ['current 0: x: reset', 'input off: x: reset']


def test_scripted_transport_catches_wrong_bytes():
    t, load = scpi_load([(b'CURR 1.0000\n', None)], 'n3300a')
    with pytest.raises(ScriptMismatch, match=r"wrote b'CURR 2.0000\\n'"):
        load.set_current(2.0)


# ------------------------------------------------------------------ supplies

def test_supply_generic_configure_and_measure():
    script = [
        (b'*CLS\n', None), (b'SYST:ERR?\n', OK), (b'OUTP OFF\n', None),
        (b'VOLT:PROT 21.5000\n', None), (b'VOLT:PROT?\n', b'21.5\n'),
        (b'VOLT 21.0000\n', None), (b'VOLT?\n', b'21.0\n'),
        (b'CURR 3.0000\n', None), (b'CURR?\n', b'3.0\n'),
        (b'SYST:ERR?\n', OK),
        (b'OUTP ON\n', None),
        (b'MEAS:VOLT?;:MEAS:CURR?\n', b'19.9;3.0\n'),
        (b'OUTP OFF\n', None), (b'OUTP?\n', b'0\n'),
    ]
    t = ScriptedTransport(script)
    s = ScpiSupply(ScpiLink(t), 'generic')
    s.configure(SupplyLimits(voltage_v=21.0, current_a=3.0, ovp_v=21.5))
    s.set_output(True)
    m = s.measure()
    assert (m.voltage_v, m.current_a) == (19.9, 3.0)
    assert s.safe_state() == []
    t.done()


def test_supply_e36xx_and_dp800_channel_syntax():
    t = ScriptedTransport([(b'*CLS\n', None), (b'INST:NSEL 2\n', None), (b'SYST:ERR?\n', OK),
                           (b'OUTP OFF\n', None), (b'VOLT:PROT 21.5000\n', None),
                           (b'VOLT:PROT:STAT ON\n', None), (b'VOLT:PROT?\n', b'21.5\n'),
                           (b'VOLT 21.0000\n', None), (b'VOLT?\n', b'21\n'),
                           (b'CURR 3.0000\n', None), (b'CURR?\n', b'3\n'), (b'SYST:ERR?\n', OK)])
    ScpiSupply(ScpiLink(t), 'e36xx', channel=2).configure(SupplyLimits())
    t.done()
    t = ScriptedTransport([(b':OUTP CH3,ON\n', None),
                           (b':MEAS:VOLT? CH3;:MEAS:CURR? CH3\n', b'20.1,2.9\n'),
                           (b':OUTP? CH3\n', b'ON\n'), (b':OUTP CH3,OFF\n', None),
                           (b':OUTP? CH3\n', b'OFF\n')])
    s = ScpiSupply(ScpiLink(t), 'dp800', channel=3)
    s.set_output(True)
    assert s.measure().voltage_v == 20.1
    assert s.output_state() is True
    s.safe_state()
    t.done()


# ------------------------------------------------------------------ analog path

def test_seed_trims_and_analog_load_bytes():
    assert seed_current_upper_limit(3.0) == 6.0
    assert seed_current_upper_limit(3.5) == 60.0
    trims = AnalogTrims.seed(6.0)
    assert trims.icmd2vprgm_gain == pytest.approx(10 / 6 / 1.012, rel=1e-15)
    assert trims.vmon2vpack_gain == pytest.approx(6 * 19.55 / 19.3742, rel=1e-15)
    v = trims.vprgm(3.0)            # 3 A -> 4.94071 V
    assert v == pytest.approx(4.940711462, abs=1e-9)
    assert trims.vprgm(-1.0) == 0.0 and trims.vprgm(100.0) == 10.0
    vmon = 19.3742 / 6 / (19.55 / 19.3742) * (19.55 / 19.3742)   # exact inverse check below
    assert trims.vpack(vmon) == pytest.approx(19.55, rel=1e-12)

    daq_t = ScriptedTransport([(b'AOUT 0,4.94071;:AIN? 0,2\n', b'3.229033,0.251000\n')])
    scpi_t = ScriptedTransport([])
    load = AnalogLoad(ScpiLoad(ScpiLink(scpi_t), 'n3300a'), ScpiDaq(ScpiLink(daq_t)),
                      trims=trims, extra_ai=(2,))
    m = load.set_and_measure(3.0)
    assert m.voltage_v == pytest.approx(3.229033 * 6 * 19.55 / 19.3742, rel=1e-12)
    assert load.last_extra == (0.251,)
    daq_t.done()


def test_daq_refuses_out_of_range_output():
    daq = ScpiDaq(ScpiLink(ScriptedTransport([])))
    with pytest.raises(ValueError, match='outside'):
        daq.write_ao(0, 12.0)


# ------------------------------------------------------------------ BK 8500 frames

def test_bk8500_frame_layout_and_checksum():
    f = bk.build_frame(0, bk.CMD_SET_CC, bk.u32(12340))   # 1.234 A in 0.1 mA
    assert len(f) == 26
    assert f[:7] == bytes([0xAA, 0x00, 0x2A, 0x34, 0x30, 0x00, 0x00])
    assert f[7:25] == bytes(18)
    assert f[25] == (0xAA + 0x2A + 0x34 + 0x30) & 0xFF == 0x38
    assert f.hex() == 'aa002a3430' + '00' * 20 + '38'
    assert bk.build_frame(1, bk.CMD_REMOTE, b'\x01').hex() == 'aa012001' + '00' * 21 + 'cc'
    assert bk.parse_frame(f) == (0, 0x2A, f[3:25])


def test_bk8500_parse_rejects_bad_frames():
    f = bytearray(bk.build_frame(0, bk.CMD_READ_INPUT))
    f[25] ^= 1
    with pytest.raises(ProtocolError, match='bad checksum'):
        bk.parse_frame(bytes(f))
    with pytest.raises(ProtocolError, match='frame of 25 bytes'):
        bk.parse_frame(bytes(25))
    with pytest.raises(ProtocolError, match='starts with 0x55'):
        bk.parse_frame(b'\x55' + bytes(25))


def status(code=0x80, addr=0):
    return bk.build_frame(addr, bk.CMD_STATUS, bytes([code]))


def test_bk8500_configure_set_measure_exact_frames():
    read = struct.pack('<IIIBH', 19876, 12340, 245270, bk.OP_REMOTE | bk.OP_INPUT_ON, 0)
    script = [
        (bk.build_frame(0, 0x20, b'\x01'), status()),
        (bk.build_frame(0, 0x2A, bk.u32(0)), status()),
        (bk.build_frame(0, 0x21, b'\x00'), status()),
        (bk.build_frame(0, 0x28, b'\x00'), status()),
        (bk.build_frame(0, 0x29), bk.build_frame(0, 0x29, b'\x00')),
        (bk.build_frame(0, 0x24, bk.u32(60000)), status()),
        (bk.build_frame(0, 0x25), bk.build_frame(0, 0x25, bk.u32(60000))),
        (bk.build_frame(0, 0x22, bk.u32(21500)), status()),
        (bk.build_frame(0, 0x23), bk.build_frame(0, 0x23, bk.u32(21500))),
        (bk.build_frame(0, 0x4E, bk.u32(15000)), status()),
        (bk.build_frame(0, 0x4F), bk.build_frame(0, 0x4F, bk.u32(15000))),
        (bk.build_frame(0, 0x21, b'\x01'), status()),
        (bk.build_frame(0, 0x2A, bk.u32(12340)), status()),
        (bk.build_frame(0, 0x5F), bk.build_frame(0, 0x5F, read)),
        (bk.build_frame(0, 0x2A, bk.u32(0)), status()),
        (bk.build_frame(0, 0x21, b'\x00'), status()),
    ]
    t = ScriptedTransport(script)
    load = bk.BK8500Load(t)
    back = load.configure(LoadLimits(current_protection_a=6.0, overvoltage_v=21.5,
                                     undervoltage_v=15.0))
    assert back.values == {'current_protection_a': 6.0, 'overvoltage_v': 21.5,
                           'undervoltage_v': 15.0}
    load.set_input(True)
    m = load.set_and_measure(1.234)
    assert (m.voltage_v, m.current_a) == (19.876, 1.234)
    assert load.last_state & bk.OP_INPUT_ON
    assert load.safe_state() == []
    t.done()


@pytest.mark.parametrize('code,text', [(0x90, 'checksum incorrect'), (0xA0, 'parameter incorrect'),
                                       (0xB0, 'unrecognized command'), (0xC0, 'invalid command')])
def test_bk8500_status_codes_raise(code, text):
    t = ScriptedTransport([(bk.build_frame(0, 0x2A, bk.u32(10000)), status(code))])
    with pytest.raises(InstrumentReportedError, match=f'status 0x{code:02X} \\({text}\\)'):
        bk.BK8500Load(t).set_current(1.0)


def test_bk8500_reply_for_other_command_is_a_protocol_error():
    t = ScriptedTransport([(bk.build_frame(0, 0x5F), bk.build_frame(0, 0x2B, bk.u32(1)))])
    with pytest.raises(ProtocolError, match='answered by frame for command 0x2B'):
        bk.BK8500Load(t).measure()


def test_bk8500_product_info_and_protection_flags():
    info = b'8502\x00' + bytes([0x05, 0x01]) + b'SN12345678'
    read = struct.pack('<IIIBH', 22000, 0, 0, bk.OP_REMOTE, bk.DS_OVER_VOLTAGE)
    t = ScriptedTransport([(bk.build_frame(0, 0x6A), bk.build_frame(0, 0x6A, info)),
                           (bk.build_frame(0, 0x5F), bk.build_frame(0, 0x5F, read))])
    load = bk.BK8500Load(t)
    assert load.identify() == 'BK,8502,SN12345678,1.05'
    assert load.drain_errors() == [(bk.DS_OVER_VOLTAGE, 'over voltage')]
    t.done()
