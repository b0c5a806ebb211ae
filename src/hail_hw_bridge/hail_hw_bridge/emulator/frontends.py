"""Protocol front ends of the bench emulator: SCPI personas and BK 8500 frames.

One emulated load sits behind several front doors (a SCPI persona over TCP and a pty, BK 8500
frames over TCP and a pty): they all act on the same :class:`~.bench.Bench`.
"""

from __future__ import annotations

import base64
import json
import struct
import zlib

from ..drivers import bk8500 as bk
from .bench import Bench, describe_state
from .scpi_parser import Call, CommandTree, ErrorQueue, ScpiError, ScpiSession, boolean, number

LOAD_IDN = {
    'n3300a': 'HEWLETT-PACKARD,6060B,HAILEMU01,A.02.01',
    'dl3000': 'RIGOL TECHNOLOGIES,DL3021,HAILEMU02,00.01.02',
    'sdl1000x': 'Siglent Technologies,SDL1020X,HAILEMU03,1.1.1.21',
    'bk8600': 'B&K Precision,8600,HAILEMU04,1.37-1.42',
    'chroma63600': 'Chroma,63640-80-80,HAILEMU05,1.00',
}
SUPPLY_IDN = {
    'generic': 'HAIL,EMU-SUPPLY,HAILEMU06,1.0',
    'e36xx': 'Keysight Technologies,E36312A,HAILEMU07,2.1.0',
    'dp800': 'RIGOL TECHNOLOGIES,DP832,HAILEMU08,00.01.16',
}
LOAD_PERSONAS = tuple(LOAD_IDN)
SUPPLY_PERSONAS = tuple(SUPPLY_IDN)


class Instrument:
    """Context of one SCPI front end: the bench, its error queue and identity."""

    def __init__(self, bench: Bench, idn: str, server=None, name: str = '', persona: str = ''):
        self.bench = bench
        self.persona = persona
        self.idn = idn
        self.server = server
        self.name = name
        self.errors = ErrorQueue()
        self.channel = 1


def _fmt(v: float) -> str:
    return f'{v:.6f}'


def _common(tree: CommandTree) -> None:
    tree.add('*IDN', lambda c: c.context.idn, query=True)
    tree.add('*OPC', lambda c: '1', query=True)
    tree.add('*CLS', lambda c: c.context.errors.clear())
    tree.add('*ESR', lambda c: '0', query=True)
    tree.add('*STB', lambda c: '0', query=True)
    tree.add('SYSTem:ERRor[:NEXT]', lambda c: c.context.errors.pop(), query=True)


# ------------------------------------------------------------------------------------ load


def _set(c: Call, fn) -> None:
    b = c.context.bench
    b.now()
    fn(b)
    b.changed()


def _require_remote(c: Call) -> None:
    if c.context.persona == 'bk8600' and not c.context.bench.load.remote:
        raise ScpiError(-200, 'not in remote: send SYST:REM first')


def build_load_tree(persona: str) -> CommandTree:
    if persona not in LOAD_IDN:
        raise ValueError(f'unknown load persona {persona!r}; known: {", ".join(LOAD_IDN)}')
    t = CommandTree()
    _common(t)

    def meas_v(c):
        return _fmt(c.context.bench.load_readback()[0])

    def meas_i(c):
        return _fmt(c.context.bench.load_readback()[1])

    def meas_p(c):
        v, i = c.context.bench.load_readback()
        return _fmt(v * i)

    t.add('MEASure[:SCALar]:VOLTage[:DC]', meas_v, query=True)
    t.add('MEASure[:SCALar]:CURRent[:DC]', meas_i, query=True)
    t.add('MEASure[:SCALar]:POWer[:DC]', meas_p, query=True)
    t.add('FETCh:VOLTage[:DC]', meas_v, query=True)
    t.add('FETCh:CURRent[:DC]', meas_i, query=True)

    def set_current(c):
        _require_remote(c)
        c.nparams(1)
        ld = c.context.bench.load
        a = number(c.params[0], 0.0, ld.range_a, default=0.0)
        _set(c, lambda b: setattr(b.load, 'setpoint_a', a))

    def get_current(c):
        return _fmt(c.context.bench.load.setpoint_a)

    def set_input(c):
        _require_remote(c)
        c.nparams(1)
        on = boolean(c.params[0])
        ld = c.context.bench.load
        if on and ld.tripped:
            raise ScpiError(-221, f'protection latched ({ld.tripped}): clear it first')
        _set(c, lambda b: setattr(b.load, 'input_on', on))

    def get_input(c):
        return '1' if c.context.bench.load.input_on else '0'

    def set_range(c):
        _require_remote(c)
        c.nparams(1)
        a = number(c.params[0], 0.0, c.context.bench.cfg.load_range_max_a)
        rng = 6.0 if a <= 6.0 else 60.0
        rng = min(rng, c.context.bench.cfg.load_range_max_a)

        def apply(b):
            b.load.range_a = rng
            b.load.setpoint_a = min(b.load.setpoint_a, rng)
        _set(c, apply)

    def get_range(c):
        return _fmt(c.context.bench.load.range_a)

    def setter(attr, lo, hi, remote=True):
        def fn(c):
            if remote:
                _require_remote(c)
            c.nparams(1)
            v = number(c.params[0], lo, hi)
            _set(c, lambda b: setattr(b.load, attr, v))
        return fn

    def getter(attr):
        return lambda c: _fmt(getattr(c.context.bench.load, attr))

    def set_bool(attr):
        def fn(c):
            _require_remote(c)
            c.nparams(1)
            v = boolean(c.params[0])
            _set(c, lambda b: setattr(b.load, attr, v))
        return fn

    def clear_prot(c):
        _set(c, lambda b: setattr(b.load, 'tripped', ''))

    def mode_cc(c):
        c.nparams(0)
        _set(c, lambda b: setattr(b.load, 'mode', 'CURR'))

    def mode_other(name):
        def fn(c):
            c.nparams(0)
            _set(c, lambda b: setattr(b.load, 'mode', name))
        return fn

    def func(c):
        _require_remote(c)
        c.nparams(1)
        u = c.params[0].upper()
        names = {'CURR': 'CURR', 'CURRENT': 'CURR', 'VOLT': 'VOLT', 'VOLTAGE': 'VOLT',
                 'RES': 'RES', 'RESISTANCE': 'RES', 'POW': 'POW', 'POWER': 'POW'}
        if u not in names:
            raise ScpiError(-224, u[:20])
        _set(c, lambda b: setattr(b.load, 'mode', names[u]))

    def get_mode(c):
        return c.context.bench.load.mode

    cur = '[:SOURce]:CURRent'
    if persona == 'n3300a':
        t.add('MODE:CURRent', mode_cc)
        t.add('MODE:VOLTage', mode_other('VOLT'))
        t.add('MODE:RESistance', mode_other('RES'))
        t.add('MODE', get_mode, query=True)
        t.add(cur + ':RANGe', set_range)
        t.add(cur + ':RANGe', get_range, query=True)
        t.add(cur + ':PROTection[:LEVel]', setter('prot_current_a', 0.0, 66.0))
        t.add(cur + ':PROTection[:LEVel]', getter('prot_current_a'), query=True)
        t.add(cur + ':PROTection:STATe', set_bool('prot_enabled'))
        t.add(cur + '[:LEVel][:IMMediate][:AMPLitude]', set_current)
        t.add(cur + '[:LEVel][:IMMediate][:AMPLitude]', get_current, query=True)
        t.add('INPut[:STATe]', set_input)
        t.add('INPut[:STATe]', get_input, query=True)
        t.add('INPut:PROTection:CLEar', clear_prot)
    elif persona == 'dl3000':
        t.add('[:SOURce]:FUNCtion', func)
        t.add('[:SOURce]:FUNCtion', get_mode, query=True)
        t.add(cur + ':RANGe', set_range)
        t.add(cur + ':RANGe', get_range, query=True)
        t.add(cur + ':VON', setter('von_v', 0.0, 150.0))
        t.add(cur + ':VON', getter('von_v'), query=True)
        t.add(cur + ':VLIMit', setter('vlim_v', 0.0, 155.0))
        t.add(cur + ':VLIMit', getter('vlim_v'), query=True)
        t.add(cur + '[:LEVel][:IMMediate]', set_current)
        t.add(cur + '[:LEVel][:IMMediate]', get_current, query=True)
        t.add('[:SOURce]:INPut[:STATe]', set_input)
        t.add('[:SOURce]:INPut[:STATe]', get_input, query=True)
        t.add('[:SOURce]:SENSe', lambda c: None)
    elif persona == 'sdl1000x':
        t.add('[:SOURce]:FUNCtion', func)
        t.add('[:SOURce]:FUNCtion', get_mode, query=True)
        t.add(cur + ':IRANGe', set_range)
        t.add(cur + ':IRANGe', get_range, query=True)
        t.add(cur + ':PROTection:STATe', set_bool('prot_enabled'))
        t.add(cur + ':PROTection:LEVel', setter('prot_current_a', 0.0, 66.0))
        t.add(cur + ':PROTection:LEVel', getter('prot_current_a'), query=True)
        t.add(cur + '[:LEVel][:IMMediate]', set_current)
        t.add(cur + '[:LEVel][:IMMediate]', get_current, query=True)
        t.add('[:SOURce]:INPut[:STATe]', set_input)
        t.add('[:SOURce]:INPut[:STATe]', get_input, query=True)
        t.add('[:SOURce]:EXTernal:INPUT[:STATe]', set_bool('ext_enabled'))
        t.add('[:SOURce]:EXTernal:INPUT[:STATe]',
              lambda c: '1' if c.context.bench.load.ext_enabled else '0', query=True)
    elif persona == 'bk8600':
        def remote(on):
            def fn(c):
                c.nparams(0)
                _set(c, lambda b: setattr(b.load, 'remote', on))
            return fn
        t.add('SYSTem:REMote', remote(True))
        t.add('SYSTem:LOCal', remote(False))
        t.add('[:SOURce]:FUNCtion', func)
        t.add('[:SOURce]:FUNCtion', get_mode, query=True)
        t.add(cur + ':PROTection[:LEVel]', setter('prot_current_a', 0.0, 66.0))
        t.add(cur + ':PROTection[:LEVel]', getter('prot_current_a'), query=True)
        t.add(cur + ':PROTection:STATe', set_bool('prot_enabled'))
        t.add('[:SOURce]:VOLTage:ON', setter('von_v', 0.0, 150.0))
        t.add('[:SOURce]:VOLTage:ON', getter('von_v'), query=True)
        t.add(cur + '[:LEVel][:IMMediate]', set_current)
        t.add(cur + '[:LEVel][:IMMediate]', get_current, query=True)
        t.add('[:SOURce]:INPut[:STATe]', set_input)
        t.add('[:SOURce]:INPut[:STATe]', get_input, query=True)
    elif persona == 'chroma63600':
        def chan(c):
            c.nparams(1)
            n = int(number(c.params[0], 1, 1))
            c.context.channel = n

        def mode(c):
            c.nparams(1)
            u = c.params[0].upper()
            if u not in ('CCL', 'CCM', 'CCH', 'CRL', 'CRH', 'CVL', 'CVH'):
                raise ScpiError(-224, u)

            def apply(b):
                b.load.mode = 'CURR' if u.startswith('CC') else u
                b.load.chroma_mode = u
                b.load.range_a = 6.0 if u == 'CCL' else min(60.0, b.cfg.load_range_max_a)
                b.load.setpoint_a = min(b.load.setpoint_a, b.load.range_a)
            _set(c, apply)

        t.add('CHANnel[:LOAD]', chan)
        t.add('CHANnel[:LOAD]', lambda c: str(c.context.channel), query=True)
        t.add('MODE', mode)
        t.add('MODE', lambda c: getattr(c.context.bench.load, 'chroma_mode', 'CCH'), query=True)
        t.add('CURRent:STATic:L1', set_current)
        t.add('CURRent:STATic:L1', get_current, query=True)
        t.add('LOAD[:STATe]', set_input)
        t.add('LOAD[:STATe]', get_input, query=True)
        t.add('LOAD:PROTection',
              lambda c: '0' if not c.context.bench.load.tripped else '1', query=True)
        t.add('LOAD:PROTection:CLEar', clear_prot)
        t.add('CONFigure:VOLTage:ON', setter('von_v', 0.0, 80.0, remote=False))
        t.add('CONFigure:VOLTage:ON', getter('von_v'), query=True)
    return t


# ------------------------------------------------------------------------------------ supply


def build_supply_tree() -> CommandTree:
    t = CommandTree()
    _common(t)

    def check_channel(c: Call, param_index: int | None = None) -> None:
        n = c.suffix(0, 1)
        if param_index is not None and len(c.params) > param_index:
            p = c.params[param_index].upper()
            if not (p.startswith('CH') and p[2:].isdigit()):
                raise ScpiError(-224, p[:20])
            n = int(p[2:])
        if n != 1:
            raise ScpiError(-222, f'channel {n} (this supply has channel 1 only)')

    def setter(attr, lo, hi):
        def fn(c):
            check_channel(c)
            c.nparams(1)
            v = number(c.params[0], lo, hi)
            _set(c, lambda b: setattr(b.supply, attr, v))
        return fn

    def getter(attr):
        def fn(c):
            check_channel(c)
            return _fmt(getattr(c.context.bench.supply, attr))
        return fn

    def output(c):
        c.nparams(1, 2)
        if len(c.params) == 2:
            check_channel(c, 0)
            on = boolean(c.params[1])
        else:
            on = boolean(c.params[0])
        s = c.context.bench.supply
        if on and s.tripped:
            raise ScpiError(-221, f'protection latched ({s.tripped}): clear it first')
        _set(c, lambda b: setattr(b.supply, 'output_on', on))

    def output_q(c):
        c.nparams(0, 1)
        if c.params:
            check_channel(c, 0)
        return '1' if c.context.bench.supply.output_on else '0'

    def meas(idx):
        def fn(c):
            c.nparams(0, 1)
            if c.params:
                check_channel(c, 0)
            return _fmt(c.context.bench.supply_readback()[idx])
        return fn

    def nsel(c):
        c.nparams(1)
        n = int(number(c.params[0], 1, 3))
        if n != 1:
            raise ScpiError(-222, f'channel {n}')

    def inst_sel(c):
        c.nparams(1)
        check_channel(c, 0)

    src = '[:SOURce#]'
    t.add(src + ':VOLTage:PROTection[:LEVel]', setter('ovp_v', 0.0, 66.0))
    t.add(src + ':VOLTage:PROTection[:LEVel]', getter('ovp_v'), query=True)
    t.add(src + ':VOLTage:PROTection:STATe', lambda c: None)
    t.add(src + ':VOLTage[:LEVel][:IMMediate][:AMPLitude]', setter('voltage_v', 0.0, 60.0))
    t.add(src + ':VOLTage[:LEVel][:IMMediate][:AMPLitude]', getter('voltage_v'), query=True)
    t.add(src + ':CURRent[:LEVel][:IMMediate][:AMPLitude]', setter('current_a', 0.0, 10.0))
    t.add(src + ':CURRent[:LEVel][:IMMediate][:AMPLitude]', getter('current_a'), query=True)
    t.add('OUTPut[:STATe]', output)
    t.add('OUTPut[:STATe]', output_q, query=True)
    t.add('OUTPut:PROTection:CLEar', lambda c: _set(c, lambda b: setattr(b.supply, 'tripped', '')))
    t.add('INSTrument:NSELect', nsel)
    t.add('INSTrument:NSELect', lambda c: '1', query=True)
    t.add('INSTrument[:SELect]', inst_sel)
    t.add('MEASure[:SCALar]:VOLTage[:DC]', meas(0), query=True)
    t.add('MEASure[:SCALar]:CURRent[:DC]', meas(1), query=True)
    return t


# ------------------------------------------------------------------------------------ DAQ


def build_daq_tree() -> CommandTree:
    t = CommandTree()
    _common(t)

    def channel(c, p):
        n = int(number(p, 0, c.context.bench.cfg.daq_channels - 1))
        return n

    def aout(c):
        c.nparams(2)
        ch = channel(c, c.params[0])
        v = number(c.params[1], -10.0, 10.0)

        def apply(b):
            b.ao[ch] = v
        _set(c, apply)

    def aout_q(c):
        c.nparams(1)
        return _fmt(c.context.bench.ao[channel(c, c.params[0])])

    def ain_q(c):
        c.nparams(1, c.context.bench.cfg.daq_channels)
        chans = [channel(c, p) for p in c.params]
        return ','.join(_fmt(v) for v in c.context.bench.read_ai(chans))

    t.add('AOUT', aout)
    t.add('AOUT', aout_q, query=True)
    t.add('AIN', ain_q, query=True)
    return t


# ------------------------------------------------------------------------------------ logger


def build_logger_tree() -> CommandTree:
    t = CommandTree()
    _common(t)

    def data(c):
        c.nparams(0, 1)
        b = c.context.bench
        b.now()
        n = int(number(c.params[0], 1, 10000)) if c.params else 1
        samples = list(b.log)[-n:]
        return ','.join(f'{s.t_s:.3f},{s.voltage_v:.6f},{s.current_a:.6f},{s.temperature_c:.3f}'
                        for s in samples) or 'NAN,NAN,NAN,NAN'

    def count(c):
        b = c.context.bench
        b.now()
        return str(b.log_count)

    t.add('LOG:DATA', data, query=True)
    t.add('LOG:COUNt', count, query=True)
    t.add('LOG:PERiod', lambda c: _fmt(c.context.bench.cfg.logger_period_s), query=True)
    return t


# ------------------------------------------------------------------------------------ control


def encode_state(state: dict) -> str:
    raw = json.dumps(state, separators=(',', ':')).encode()
    return base64.b64encode(zlib.compress(raw, 6)).decode('ascii')


def decode_state(blob: str) -> dict:
    try:
        return json.loads(zlib.decompress(base64.b64decode(blob.strip().strip('"'),
                                                          validate=True)))
    except Exception as exc:  # noqa: BLE001
        raise ScpiError(-224, f'bad state blob: {exc.__class__.__name__}') from exc


def build_control_tree() -> CommandTree:
    """Emulator-only commands. Real instruments never see these (separate endpoint)."""
    t = CommandTree()
    _common(t)

    def b(c) -> Bench:
        return c.context.bench

    def set_time(c):
        c.nparams(1)
        bench = b(c)
        if not bench.lockstep:
            raise ScpiError(-221, 'EMUL:TIME needs lockstep mode (EMUL:MODE LOCK)')
        ts = number(c.params[0], 0.0, None)
        if ts < bench.t_s:
            raise ScpiError(-222, f'time {ts} is before the emulator time {bench.t_s}')
        bench.advance_to(ts)

    def mode(c):
        c.nparams(1)
        u = c.params[0].upper()
        if u in ('LOCK', 'LOCKSTEP'):
            b(c).set_lockstep(True)
        elif u in ('REAL', 'REALTIME'):
            b(c).set_lockstep(False)
        else:
            raise ScpiError(-224, u[:20])

    def state_q(c):
        return '"' + encode_state(b(c).get_state()) + '"'

    def state_set(c):
        c.nparams(1)
        st = decode_state(c.params[0])
        try:
            b(c).set_state(st)
        except (KeyError, TypeError, ValueError) as exc:
            raise ScpiError(-224, f'bad state: {exc}') from exc

    def fault(kind):
        def fn(c):
            c.nparams(1)
            server = c.context.server
            ep = c.params[0].lower()
            if server is None or ep not in server.endpoints:
                raise ScpiError(-224, f'unknown endpoint {ep!r}')
            server.set_link_fault(ep, kind)
        return fn

    def stuck(c):
        c.nparams(1)
        on = boolean(c.params[0])
        bench = b(c)
        bench.faults.stuck = on
        if not on:
            bench.stuck_values.clear()

    def otemp(c):
        c.nparams(1)
        b(c).force_temperature(number(c.params[0], -40.0, 150.0))

    def ovolt(c):
        c.nparams(1)
        v = number(c.params[0], 0.0, 100.0)
        _set(c, lambda bb: setattr(bb.faults, 'ovolt_v', v))

    def uvolt(c):
        c.nparams(1)
        v = number(c.params[0], 0.0, 100.0)
        _set(c, lambda bb: setattr(bb.faults, 'ovolt_v', -v))

    def clear(c):
        c.nparams(0)
        bench = b(c)
        bench.faults.stuck = False
        bench.stuck_values.clear()
        bench.faults.ovolt_v = 0.0
        if c.context.server is not None:
            c.context.server.clear_link_faults()
        bench.changed()

    def latency(c):
        c.nparams(2)
        server = c.context.server
        ep = c.params[0].lower()
        if server is None or ep not in server.endpoints:
            raise ScpiError(-224, f'unknown endpoint {ep!r}')
        server.endpoints[ep].latency_s = number(c.params[1], 0.0, 10.0)

    def imp(c):
        c.nparams(2)
        name = c.params[0].lower()
        bench = b(c)
        if not hasattr(bench.imp, name):
            raise ScpiError(-224, f'unknown imperfection {name!r}')
        setattr(bench.imp, name, number(c.params[1]))
        bench.now()
        bench.changed()

    def imp_preset(c):
        c.nparams(1)
        u = c.params[0].upper()
        from .bench import Imperfections
        bench = b(c)
        if u == 'IDEAL':
            bench.imp = Imperfections.ideal()
        elif u == 'SEED':
            bench.imp = Imperfections.seed(bench.rng)
        else:
            raise ScpiError(-224, u[:20])
        bench.changed()

    def seed(c):
        c.nparams(1)
        import numpy as np
        b(c).rng = np.random.default_rng(int(number(c.params[0], 0, 2**63 - 1)))

    def model(c):
        c.nparams(1)
        server = c.context.server
        name = c.params[0].lower()
        if server is None:
            raise ScpiError(-200, 'no server')
        try:
            server.set_load_persona(name)
        except ValueError as exc:
            raise ScpiError(-224, str(exc)[:60]) from exc

    def pack_q(c):
        s = describe_state(b(c))
        return ','.join(_fmt(s[k]) for k in ('t_s', 'soc', 'temperature_c', 'v_term', 'i_pack',
                                             'i_load', 'i_supply'))

    def load_q(c):
        ld = b(c).load
        b(c).now()
        return f'{int(ld.input_on)},{_fmt(ld.setpoint_a)},{_fmt(b(c).i_load)},"{ld.tripped}"'

    def supply_q(c):
        s = b(c).supply
        b(c).now()
        return f'{int(s.output_on)},{_fmt(b(c).i_supply)},"{s.tripped}"'

    def ports_q(c):
        return json.dumps(c.context.server.describe(), separators=(',', ':'))

    def stop(c):
        c.context.server.request_stop('EMUL:STOP')

    t.add('EMULator:TIME', set_time)
    t.add('EMULator:TIME', lambda c: repr(b(c).now()), query=True)
    t.add('EMULator:MODE', mode)
    t.add('EMULator:MODE', lambda c: 'LOCK' if b(c).lockstep else 'REAL', query=True)
    t.add('EMULator:STATe', state_set)
    t.add('EMULator:STATe', state_q, query=True)
    t.add('EMULator:SEED', seed)
    t.add('EMULator:FAULt:DROP', fault('drop'))
    t.add('EMULator:FAULt:MUTE', fault('mute'))
    t.add('EMULator:FAULt:GARBage', fault('garbage'))
    t.add('EMULator:FAULt:STUCk', stuck)
    t.add('EMULator:FAULt:OTEMp', otemp)
    t.add('EMULator:FAULt:OVOLt', ovolt)
    t.add('EMULator:FAULt:UVOLt', uvolt)
    t.add('EMULator:FAULt:CLEar', clear)
    t.add('EMULator:LATency', latency)
    t.add('EMULator:IMPerfection', imp)
    t.add('EMULator:IMPerfection:PRESet', imp_preset)
    t.add('EMULator:MODel', model)
    t.add('EMULator:PACK', pack_q, query=True)
    t.add('EMULator:LOAD', load_q, query=True)
    t.add('EMULator:SUPPly', supply_q, query=True)
    t.add('EMULator:PORTs', ports_q, query=True)
    t.add('EMULator:STOP', stop)
    return t


# ------------------------------------------------------------------------------------ BK 8500


class BK8500Frontend:
    """Frame handler for the BK 8500 binary protocol, acting on the bench's load."""

    MODEL = b'8502\x00'
    SERIAL = b'HAILEMU09\x00'

    def __init__(self, bench: Bench, address: int = 0):
        self.bench = bench
        self.address = address

    def _status(self, code: int) -> bytes:
        return bk.build_frame(self.address, bk.CMD_STATUS, bytes([code]))

    def handle(self, frame: bytes) -> bytes | None:
        if bk.checksum(frame) != frame[25]:
            return self._status(0x90)
        addr, cmd, data = frame[1], frame[2], frame[3:25]
        if addr != self.address:
            return None
        b = self.bench
        ld = b.load
        u32 = struct.unpack_from('<I', data)[0]
        if cmd == bk.CMD_PRODUCT_INFO:
            payload = self.MODEL + bytes([0x05, 0x01]) + self.SERIAL
            return bk.build_frame(self.address, cmd, payload)
        if cmd == bk.CMD_REMOTE:
            if data[0] not in (0, 1):
                return self._status(0xA0)
            ld.remote = bool(data[0])
            return self._status(0x80)
        if not ld.remote and cmd not in (bk.CMD_READ_INPUT,):
            return self._status(0xC0)
        b.now()

        def done(fn):
            fn()
            b.changed()
            return self._status(0x80)

        if cmd == bk.CMD_INPUT:
            if data[0] not in (0, 1):
                return self._status(0xA0)
            if data[0] and ld.tripped:
                return self._status(0xC0)
            return done(lambda: setattr(ld, 'input_on', bool(data[0])))
        if cmd == bk.CMD_SET_MODE:
            if data[0] > 3:
                return self._status(0xA0)
            return done(lambda: setattr(ld, 'mode', ('CURR', 'VOLT', 'POW', 'RES')[data[0]]))
        if cmd == bk.CMD_GET_MODE:
            m = {'CURR': 0, 'VOLT': 1, 'POW': 2, 'RES': 3}.get(ld.mode, 0)
            return bk.build_frame(self.address, cmd, bytes([m]))
        if cmd == bk.CMD_SET_CC:
            a = u32 / 10000.0
            if a > b.cfg.load_range_max_a:
                return self._status(0xA0)
            return done(lambda: (setattr(ld, 'setpoint_a', a),
                                 setattr(ld, 'range_a', b.cfg.load_range_max_a)))
        simple = {
            bk.CMD_SET_MAX_I: ('prot_current_a', 10000.0, True),
            bk.CMD_SET_MAX_V: ('vlim_v', 1000.0, False),
            bk.CMD_SET_MIN_V: ('von_v', 1000.0, False),
            bk.CMD_SET_MAX_P: ('max_power_w', 1000.0, False),
        }
        if cmd in simple:
            attr, scale, enable = simple[cmd]

            def apply():
                setattr(ld, attr, u32 / scale)
                if enable:
                    ld.prot_enabled = True
            return done(apply)
        reads = {bk.CMD_GET_MAX_I: ('prot_current_a', 10000.0), bk.CMD_GET_MAX_V: ('vlim_v', 1000.0),
                 bk.CMD_GET_MIN_V: ('von_v', 1000.0), bk.CMD_GET_MAX_P: ('max_power_w', 1000.0),
                 bk.CMD_GET_CC: ('setpoint_a', 10000.0)}
        if cmd in reads:
            attr, scale = reads[cmd]
            return bk.build_frame(self.address, cmd, bk.u32(int(round(getattr(ld, attr) * scale))))
        if cmd == bk.CMD_READ_INPUT:
            v, i = b.load_readback()
            state = (bk.OP_REMOTE if ld.remote else 0) | (bk.OP_INPUT_ON if ld.input_on else 0)
            demand = {'over voltage': bk.DS_OVER_VOLTAGE, 'over current': bk.DS_OVER_CURRENT,
                      'over power': bk.DS_OVER_POWER}.get(ld.tripped, 0)
            payload = struct.pack('<IIIBH', max(0, int(round(v * 1000))),
                                  max(0, int(round(i * 10000))),
                                  max(0, int(round(v * i * 1000))), state, demand)
            return bk.build_frame(self.address, cmd, payload)
        return self._status(0xB0)


def make_scpi_session(tree: CommandTree, inst: Instrument) -> ScpiSession:
    return ScpiSession(tree, inst, inst.errors)
