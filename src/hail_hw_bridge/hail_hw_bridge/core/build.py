"""Build the instruments of a bench file (drivers + transports) for :class:`BridgeCore`."""

from __future__ import annotations

from ..config import BenchFile, resolve_resource
from ..drivers.analog import LM35, AnalogLoad, AnalogTrims, ScpiDaq
from ..drivers.bk8500 import BK8500Load
from ..drivers.scpi import ScpiLink
from ..drivers.scpi_load import ScpiLoad
from ..drivers.scpi_supply import ScpiSupply
from ..errors import InstrumentError
from ..transport import SerialTransport, VisaTransport
from .bridge_core import Instruments
from .command import seed_upper_limit


def build_instruments(bench: BenchFile, endpoints: dict | None = None,
                      lockstep: bool = False) -> Instruments:
    opened: list = []

    def visa(res: str, timeout_s: float) -> ScpiLink:
        t = VisaTransport(resolve_resource(res, endpoints), timeout_s=timeout_s)
        opened.append(t)
        return ScpiLink(t)

    try:
        ld = bench.load
        daq_links: dict[str, ScpiDaq] = {}
        temp_from_extra = None
        if ld.driver == 'bk8500':
            t = SerialTransport(resolve_resource(ld.resource, endpoints), baud_rate=ld.baud_rate,
                                timeout_s=ld.timeout_s)
            opened.append(t)
            load = BK8500Load(t, address=ld.address)
        else:
            scpi = ScpiLoad(visa(ld.resource, ld.timeout_s), ld.dialect, channel=ld.channel,
                            measure_current=ld.measure_current)
            if ld.driver == 'scpi':
                load = scpi
            else:
                a = ld.analog
                daq = ScpiDaq(visa(a.daq_resource, ld.timeout_s))
                daq_links[a.daq_resource] = daq
                supply_a = bench.supply.current_a if bench.supply else 0.0
                upper = ld.range_a or bench.command.load_upper_limit_a or seed_upper_limit(supply_a)
                trims = AnalogTrims(
                    icmd2vprgm_gain=a.icmd2vprgm_gain or 10.0 / upper / 1.012,
                    vprgm_offset_v=a.vprgm_offset_v, vmon2vpack_gain=a.vmon2vpack_gain,
                    vmon_offset_v=a.vmon_offset_v)
                tcfg = bench.temperature
                extra = ()
                if tcfg.source == 'analog' and (tcfg.daq_resource in (None, a.daq_resource)):
                    extra = (tcfg.channel,)
                    temp_from_extra = 0
                load = AnalogLoad(scpi, daq, ao_channel=a.ao_channel, vmon_channel=a.vmon_channel,
                                  trims=trims, extra_ai=extra)
        supply = None
        if bench.supply is not None:
            s = bench.supply
            supply = ScpiSupply(visa(s.resource, s.timeout_s), s.dialect, channel=s.channel)
        temperature = None
        tcfg = bench.temperature
        if tcfg.source == 'analog' and temp_from_extra is None:
            res = tcfg.daq_resource
            if res is None:
                raise InstrumentError('temperature.daq_resource is needed unless the load is '
                                      'analog-programmed on the same DAQ')
            daq = daq_links.get(res) or ScpiDaq(visa(res, 0.5))
            temperature = LM35(daq, tcfg.channel, volts_per_c=tcfg.volts_per_c,
                               offset_c=tcfg.offset_c)
        logger = visa(bench.logger.resource, 1.0) if bench.logger else None
        control = (visa(bench.emulator_control, 2.0)
                   if (bench.emulator_control and lockstep) else None)
        return Instruments(load=load, supply=supply, temperature=temperature,
                           temp_from_extra=temp_from_extra,
                           temp_volts_per_c=tcfg.volts_per_c, temp_offset_c=tcfg.offset_c,
                           logger=logger, control=control)
    except Exception:
        for t in opened:
            t.close()
        raise
