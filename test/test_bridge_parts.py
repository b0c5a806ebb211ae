"""The bridge core's parts on their own: the safety chain (no I/O), the lifecycle state, the
instrument session with scripted instruments, and the emulator-control and logger drivers' bytes."""

from __future__ import annotations

import base64
import json
import math
import zlib

import pytest

from hail_hw_bridge.core.bridge_core import BridgeCore, BridgeState
from hail_hw_bridge.core.safety import (DEAD, GOOD, OVERHEAT, UNSPEC_FAILURE, WATCHDOG,
                                        SafetyChain)
from hail_hw_bridge.core.scaling import PackScaling
from hail_hw_bridge.core.session import InstrumentSession, Instruments
from hail_hw_bridge.core.settings import CoreSettings
from hail_hw_bridge.drivers.emulator_control import ScpiEmulatorControl
from hail_hw_bridge.drivers.logger import ScpiLogger
from hail_hw_bridge.drivers.scpi import ScpiLink
from hail_hw_bridge.drivers.scpi_load import ScpiLoad
from hail_hw_bridge.errors import InstrumentError
from hail_hw_bridge.transport import ScriptedTransport

OK = b'0,"No error"\n'


def test_safety_chain_verdicts_in_order():
    s = CoreSettings(temp_debounce=1, current_debounce=1)
    chain = SafetyChain(s, supply_current_a=0.0, period_ns=1_000_000)
    chain.arm(0)
    assert chain.commands(10.0, 0.001) == (1.0, 1.0)           # slew: 1 A per ms
    assert chain.judge(25.0, 19.5, 1.0, 1.0, True) == (GOOD, '')
    assert chain.judge(46.0, 14.0, 1.0, 1.0, True)[0] == OVERHEAT   # thermal before voltage
    chain = SafetyChain(s, 0.0, 1_000_000)
    assert chain.judge(46.0, 19.5, 1.0, 1.0, False) == (GOOD, '')  # no sensor: no thermal trip
    assert chain.judge(25.0, 19.5, 1.0, 2.0, False)[0] == UNSPEC_FAILURE
    health, why = SafetyChain(CoreSettings(voltage_limits=s.voltage_limits.__class__(debounce=1)),
                              0.0, 1_000_000).judge(25.0, 14.0, 0.0, 0.0, False)
    assert health == DEAD and 'below the 15 V limit' in why
    assert math.isnan(chain.temperature(None))
    assert chain.temperature(30.0) == 30.0


def test_safety_chain_watchdog_and_first_command_deadline():
    chain = SafetyChain(CoreSettings(watchdog_periods=5, first_command_timeout_s=1.0), 0.0,
                        1_000_000)
    chain.arm(0)
    assert chain.watchdog_verdict(999_999_999) is None
    health, why = chain.watchdog_verdict(1_000_000_001)
    assert health == WATCHDOG and 'no first command within 1 s' in why
    chain.feed(2_000_000_000)
    assert chain.watchdog_verdict(2_005_000_001) == (WATCHDOG, 'no command for 5 I/O periods (5 ms)')


class FakeLoad:
    name = 'fake'

    def __init__(self):
        self.calls = []

    def __getattr__(self, item):
        def fn(*a):
            self.calls.append((item, *a))
            return {'input_state': True, 'safe_state': [], 'identify': 'FAKE'}.get(item)
        return fn


def test_lifecycle_state_is_an_enum_owned_by_the_core():
    core = BridgeCore(CoreSettings(), PackScaling(7, 111), Instruments(load=FakeLoad()))
    assert core.state is BridgeState.UNCONFIGURED and core.state == 'unconfigured'
    with pytest.raises(AttributeError):
        core.state = 'active'
    with pytest.raises(RuntimeError, match="activate from state 'unconfigured'"):
        core.activate()
    core.shutdown()
    assert core.state is BridgeState.FINALIZED and f'{core.state}' == 'finalized'
    with pytest.raises(RuntimeError, match="configure from state 'finalized'"):
        core.configure()


def test_session_write_then_read_is_one_round_trip():
    t = ScriptedTransport([(b'CURR 1.0000;:MEAS:VOLT?;:MEAS:CURR?\n', b'19.5;1.0\n')])
    session = InstrumentSession(Instruments(load=ScpiLoad(ScpiLink(t), 'n3300a')),
                                CoreSettings())
    session.write(0, 1.0)
    m, temp = session.read()
    assert (m.voltage_v, m.current_a, temp, session.n_steps) == (19.5, 1.0, None, 1)
    t.done()


def test_session_lockstep_time_goes_first_and_must_follow():
    ctl = ScriptedTransport([(b'EMUL:TIME 1.5;:EMUL:TIME?\n', b'1.5\n'),
                             (b'EMUL:TIME 2.0;:EMUL:TIME?\n', b'1.5\n')])
    load = ScriptedTransport([(b'CURR 0.5000;:MEAS:VOLT?;:MEAS:CURR?\n', b'19.5;0.5\n')])
    session = InstrumentSession(
        Instruments(load=ScpiLoad(ScpiLink(load), 'n3300a'),
                    control=ScpiEmulatorControl(ScpiLink(ctl))), CoreSettings(lockstep=True))
    session.write(1_500_000_000, 0.5)
    session.read()
    with pytest.raises(InstrumentError, match='does not follow the sim time 2.0 s'):
        session.write(2_000_000_000, 0.5)
    ctl.done()
    load.done()


def test_emulator_control_and_logger_bytes():
    blob = base64.b64encode(zlib.compress(json.dumps({'t_s': 2.5}).encode())).decode()
    t = ScriptedTransport([
        (b'EMUL:STATE?\n', f'"{blob}"\n'.encode()),
        (b'SYST:ERR?\n', OK),
        (f'EMUL:STATE "{blob}";:EMUL:TIME?\n'.encode(), b'2.5\n'),
        (b'SYST:ERR?\n', OK),
    ])
    ctl = ScpiEmulatorControl(ScpiLink(t))
    assert ctl.get_state() == blob
    assert ctl.set_state(blob) == 2.5
    t.done()
    t = ScriptedTransport([(b'EMUL:STATE?\n', b'"bm90"\n')])
    with pytest.raises(ValueError, match='not an emulator state blob'):
        ScpiEmulatorControl(ScpiLink(t)).get_state()
    t = ScriptedTransport([(b'LOG:COUN?\n', b'3\n'),
                           (b'LOG:DATA? 2\n', b'2.000,19.5,1.0,25.0,4.000,19.4,1.0,25.1\n')])
    log = ScpiLogger(ScpiLink(t))
    assert log.count() == 3
    assert log.latest(2) == [(2.0, 19.5, 1.0, 25.0), (4.0, 19.4, 1.0, 25.1)]
    t.done()
