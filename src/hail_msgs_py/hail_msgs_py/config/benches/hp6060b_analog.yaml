# Example hardware bench (the seed's): HP/Agilent 6060B on GPIB address 1 for setup and safety,
# its rear 0-10 V programming input and voltage monitor on a DAQ, a supply on USB-TMC.
# The DAQ here is any SCPI box with AOUT/AIN? (the emulator's protocol); a vendor DAQ board
# (NI-DAQmx, Quanser, LabJack) plugs in as another AnalogIO backend (docs/instruments.md).
kind: bench
name: hp6060b_analog
description: HP 6060B analog-programmed, supply in parallel, LM35 comparator backed by software trip
load:
  driver: analog
  dialect: hp6060b
  resource: GPIB0::1::INSTR
  timeout_s: 1.0
  range_a: 6.0
  protection_a: 6.6
  analog:
    daq_resource: TCPIP::127.0.0.1::5026::SOCKET
    ao_channel: 0
    vmon_channel: 0
    vmon2vpack_gain: 6.054134673328447
supply:
  dialect: e36xx
  resource: USB0::0x2A8D::0x1102::MY00000000::INSTR
  channel: 1
  voltage_v: 21.0
  current_a: 3.0
  ovp_v: 21.5
temperature:
  source: analog
  channel: 2
logger:
  resource: TCPIP::127.0.0.1::5027::SOCKET
command:
  min_test_current_a: -3.0
  max_test_current_a: 3.0
  slew_a_per_s: 500.0
  quantum_a: 0.02
watchdog_periods: 50
