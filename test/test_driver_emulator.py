"""Every driver against the bench emulator over real TCP and a pty (the production code path)."""

from __future__ import annotations

import time

import pytest

from hail_hw_bridge.drivers.analog import LM35, AnalogLoad, AnalogTrims, ScpiDaq
from hail_hw_bridge.drivers.bk8500 import BK8500Load
from hail_hw_bridge.drivers.scpi import ScpiLink
from hail_hw_bridge.drivers.scpi_load import open_scpi_load
from hail_hw_bridge.drivers.scpi_supply import ScpiSupply
from hail_hw_bridge.emulator.launcher import EmulatorProcess
from hail_hw_bridge.errors import LinkError, LinkTimeout, ProtocolError
from hail_hw_bridge.interfaces import LoadLimits, SupplyLimits
from hail_hw_bridge.transport import SerialTransport, VisaTransport


@pytest.fixture(scope='module')
def emu():
    with EmulatorProcess(['--lockstep']) as e:
        yield e


@pytest.fixture(autouse=True)
def _clean(emu):
    emu.control('EMUL:FAULT:CLEAR')
    emu.control('EMUL:IMP:PRES IDEAL')
    yield
    emu.control('EMUL:FAULT:CLEAR')


LIMITS = {
    'n3300a': LoadLimits(current_range_a=6.0, current_protection_a=6.6, undervoltage_v=15.0),
    'dl3000': LoadLimits(current_range_a=6.0, undervoltage_v=15.0, overvoltage_v=21.5),
    'sdl1000x': LoadLimits(current_range_a=6.0, current_protection_a=6.6),
    'bk8600': LoadLimits(current_range_a=None, current_protection_a=6.6, undervoltage_v=15.0),
    'chroma63600': LoadLimits(current_range_a=6.0, undervoltage_v=15.0),
}


@pytest.mark.parametrize('via', ['tcp', 'pty'])
@pytest.mark.parametrize('dialect', sorted(LIMITS))
def test_scpi_load_dialects(emu, dialect, via):
    emu.control(f'EMUL:MODEL {dialect}')
    load = open_scpi_load(emu.resource('load', via), dialect, timeout_s=2.0)
    try:
        if via == 'tcp':
            assert load.link.transport.nodelay is True
        assert 'HAILEMU' in load.identify()
        back = load.configure(LIMITS[dialect])
        assert back.values.get('current_protection_a', 6.6) == pytest.approx(6.6)
        assert back.values.get('undervoltage_v', 15.0) == pytest.approx(15.0)
        assert emu.load_state()[0] is False
        load.set_input(True)
        assert load.input_state() is True
        m = load.set_and_measure(1.5)
        on, sp, i_true, _ = emu.load_state()
        assert on and sp == 1.5 and i_true == pytest.approx(1.5)
        assert m.current_a == pytest.approx(1.5)
        assert m.voltage_v == pytest.approx(emu.pack_state()['v_term'], abs=1e-5)
        load.link.write('NOT:A:COMMAND')
        assert load.drain_errors()[0][0] == -113
        assert load.safe_state() == []
        on, sp, i_true, _ = emu.load_state()
        assert (on, sp, i_true) == (False, 0.0, 0.0)
    finally:
        load.safe_state()
        load.close()


@pytest.mark.parametrize('via', ['pty', 'tcp'])
def test_bk8500_binary_over_pty_and_socket(emu, via):
    load = BK8500Load(SerialTransport(emu.serial_url('bk8500', via), timeout_s=2.0))
    try:
        assert load.identify() == 'BK,8502,HAILEMU09,1.05'
        back = load.configure(LoadLimits(current_protection_a=6.0, overvoltage_v=21.5,
                                         undervoltage_v=15.0))
        assert back.values == {'current_protection_a': 6.0, 'overvoltage_v': 21.5,
                               'undervoltage_v': 15.0}
        load.set_input(True)
        m = load.set_and_measure(2.3456)
        assert emu.load_state()[:3] == (True, 2.3456, 2.3456)
        assert m.current_a == 2.3456
        assert m.voltage_v == pytest.approx(emu.pack_state()['v_term'], abs=1e-3)
        assert load.input_state() is True
        assert load.safe_state() == []
        assert emu.load_state()[:3] == (False, 0.0, 0.0)
    finally:
        load.close()


@pytest.mark.parametrize('persona', ['generic', 'e36xx', 'dp800'])
def test_supply_over_tcp_and_pty(persona):
    with EmulatorProcess(['--lockstep', '--supply-persona', persona]) as e:
        for via in ('tcp', 'pty'):
            sup = ScpiSupply(ScpiLink(VisaTransport(e.resource('supply', via), timeout_s=2.0)),
                             persona)
            sup.identify()
            back = sup.configure(SupplyLimits(voltage_v=21.0, current_a=3.0, ovp_v=21.5))
            assert back.values == {'ovp_v': 21.5, 'voltage_v': 21.0, 'current_a': 3.0}
            sup.set_output(True)
            assert sup.output_state() is True
            m = sup.measure()
            assert m.current_a == pytest.approx(3.0)
            assert e.pack_state()['i_pack'] == pytest.approx(-3.0)   # charging the test pack
            assert sup.safe_state() == []
            assert e.control('EMUL:SUPP?').startswith('0,')
            sup.close()


@pytest.mark.parametrize('via', ['tcp', 'pty'])
def test_analog_load_with_seed_trims_is_accurate(emu, via):
    """The seed's analog path: appendix A trims cancel the load's programming/monitor errors."""
    emu.control('EMUL:MODEL n3300a')
    emu.control('EMUL:IMP analog_prog_gain,1.012')
    emu.control(f'EMUL:IMP vmon_gain,{19.3742 / 19.55!r}')
    scpi = open_scpi_load(emu.resource('load', via), 'n3300a')
    daq = ScpiDaq(ScpiLink(VisaTransport(emu.resource('daq', via))))
    load = AnalogLoad(scpi, daq, trims=AnalogTrims.seed(6.0), extra_ai=(2,))
    try:
        load.configure(LoadLimits(current_range_a=6.0))
        load.set_input(True)
        m = load.set_and_measure(3.0)
        st = emu.pack_state()
        assert st['i_load'] == pytest.approx(3.0, rel=1e-5)     # 1/1.012 trim vs gain 1.012
        assert m.voltage_v == pytest.approx(st['v_term'], abs=1e-4)
        assert LM35(daq, 2).from_volts(load.last_extra[0]) == pytest.approx(25.0, abs=0.01)
        assert load.safe_state() == []
        assert emu.load_state()[0] is False
        assert float(emu.control('EMUL:PACK?').split(',')[5]) == 0.0
    finally:
        load.safe_state()
        load.close()


def test_serial_resource_over_tcp_asrlsocket(emu):
    """pyvisa-py serial sessions go through serial_for_url: ASRLsocket:// reaches a TCP port."""
    emu.control('EMUL:MODEL n3300a')
    load = open_scpi_load(emu.resource('load', 'asrlsocket'), 'n3300a')
    try:
        assert load.identify().startswith('HEWLETT-PACKARD,6060B')
        load.configure(LoadLimits(current_range_a=6.0))
        load.set_input(True)
        assert load.set_and_measure(0.75).current_a == pytest.approx(0.75)
        assert load.safe_state() == []
    finally:
        load.close()


def test_rigol_has_no_analog_input_in_this_driver(emu):
    emu.control('EMUL:MODEL dl3000')
    scpi = open_scpi_load(emu.resource('load'), 'dl3000')
    try:
        with pytest.raises(Exception, match='no external analog programming input'):
            scpi.enable_analog()
    finally:
        scpi.close()


# ------------------------------------------------------------------ link faults

def _fresh_load(emu, via='tcp', timeout_s=0.5):
    emu.control('EMUL:MODEL n3300a')
    load = open_scpi_load(emu.resource('load', via), 'n3300a', timeout_s=timeout_s)
    load.configure(LoadLimits(current_range_a=6.0))
    load.set_input(True)
    load.set_and_measure(1.0)
    return load


def test_dropped_link_is_a_link_error_and_reconnect_is_refused(emu):
    load = _fresh_load(emu)
    emu.control('EMUL:FAULT:DROP load')
    t0 = time.monotonic()
    with pytest.raises(LinkError, match='closed by the instrument|reset|Broken pipe'):
        for _ in range(3):
            load.set_and_measure(1.0)
    assert time.monotonic() - t0 < 3.0
    problems = load.safe_state()               # never raises, says what failed
    assert problems and all(isinstance(p, str) for p in problems)
    load.close()
    with pytest.raises(LinkError, match='refused|cannot open'):
        VisaTransport(emu.resource('load'), timeout_s=0.5).write(b'*IDN?\n')


def test_muted_link_times_out_cleanly(emu):
    load = _fresh_load(emu)
    emu.control('EMUL:FAULT:MUTE load')
    t0 = time.monotonic()
    with pytest.raises(LinkTimeout, match='no reply within 500 ms'):
        load.set_and_measure(1.0)
    assert 0.4 < time.monotonic() - t0 < 2.0
    load.close()


@pytest.mark.parametrize('via', ['tcp', 'pty'])
def test_garbage_replies_are_protocol_errors(emu, via):
    load = _fresh_load(emu, via)
    emu.control('EMUL:FAULT:GARB load')
    with pytest.raises(ProtocolError, match='not ASCII'):
        load.set_and_measure(1.0)
    emu.control('EMUL:FAULT:CLEAR')
    load.link.transport.discard_input()
    assert load.safe_state() == []
    load.close()


def test_bk8500_garbage_and_mute(emu):
    load = BK8500Load(SerialTransport(emu.serial_url('bk8500', 'pty'), timeout_s=0.3))
    load.configure(LoadLimits(current_protection_a=None, overvoltage_v=None, undervoltage_v=None))
    emu.control('EMUL:FAULT:GARB bk8500')
    with pytest.raises(ProtocolError, match='starts with|bad checksum'):
        load.measure()
    emu.control('EMUL:FAULT:MUTE bk8500')
    with pytest.raises(LinkTimeout, match='no reply within 0.3 s'):
        load.measure()
    emu.control('EMUL:FAULT:CLEAR')
    load.transport.discard_input()
    assert load.safe_state() == []
    load.close()


def test_stuck_readings_freeze(emu):
    load = _fresh_load(emu)
    emu.control('EMUL:FAULT:STUCK ON')
    a = load.set_and_measure(1.0)
    b = load.set_and_measure(3.0)
    assert a == b
    emu.control('EMUL:FAULT:STUCK OFF')
    assert load.set_and_measure(3.0).current_a == pytest.approx(3.0)
    load.safe_state()
    load.close()


def test_closed_port_maps_to_link_error():
    import socket
    s = socket.socket()
    s.bind(('127.0.0.1', 0))
    port = s.getsockname()[1]
    s.close()
    with pytest.raises(LinkError, match=f'TCPIP::127.0.0.1::{port}::SOCKET'):
        t = VisaTransport(f'TCPIP::127.0.0.1::{port}::SOCKET', timeout_s=0.5)
        ScpiLink(t).query('*IDN?')


def test_lockstep_time_advances_the_emulated_pack(emu):
    load = _fresh_load(emu)
    t0 = float(emu.control('EMUL:TIME?'))
    soc0 = emu.pack_state()['soc']
    load.set_and_measure(3.0)
    emu.control(f'EMUL:TIME {t0 + 10.0!r}')
    st = emu.pack_state()
    assert st['t_s'] == pytest.approx(t0 + 10.0)
    assert soc0 - st['soc'] == pytest.approx(3.0 * 10.0 / 7232.36, abs=2e-6)   # CGR18650A; 6 decimals
    load.safe_state()
    load.close()


def test_realtime_mode_the_2s_logger_and_a_given_port():
    import socket
    s = socket.socket()
    s.bind(('127.0.0.1', 0))
    port = s.getsockname()[1]
    s.close()
    with EmulatorProcess(['--logger-period', '0.2', '--port', f'logger={port}']) as e:
        assert e.port('logger') == port
        assert all(ep['tcp'] for ep in e.info['endpoints'].values())
        assert e.info['host'] == '127.0.0.1'
        listening = {}                            # every listener is on loopback only
        with open('/proc/net/tcp') as f:
            for line in f.readlines()[1:]:
                local, state = line.split()[1], line.split()[3]
                if state == '0A':                 # LISTEN
                    addr, p = local.split(':')
                    listening[int(p, 16)] = addr
        for ep in e.info['endpoints'].values():
            assert listening[ep['tcp']] == '0100007F'
        log = ScpiLink(VisaTransport(e.resource('logger')))
        deadline = time.monotonic() + 5
        while int(log.query('LOG:COUN?')) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        vals = log.query_floats('LOG:DATA? 2', 8)
        assert vals[4] - vals[0] == pytest.approx(0.2, abs=1e-9)
        assert 18 < vals[1] < 21 and vals[3] == pytest.approx(25.0, abs=0.1)
        assert float(e.control('EMUL:TIME?')) > 0.35


def test_gpib_like_latency(emu):
    load = _fresh_load(emu, timeout_s=2.0)
    emu.control('EMUL:LAT load,0.25')
    try:
        t0 = time.monotonic()
        m = load.set_and_measure(2.0)
        dt = time.monotonic() - t0
        assert 0.25 <= dt < 1.0 and m.current_a == pytest.approx(2.0)
    finally:
        emu.control('EMUL:LAT load,0')
        load.safe_state()
        load.close()
