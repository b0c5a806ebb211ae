# A SCPI-only bench on hail-bench: the load set and read in one compound message per period
# (CURR x;:MEAS:VOLT?;:MEAS:CURR?), no supply, LM35 read from the DAQ every 10 periods.
kind: bench
name: emulated_scpi
description: SCPI load (6060B dialect), no supply, LM35 on the emulator DAQ
load:
  driver: scpi
  dialect: n3300a
  resource: emulator:load
  range_a: 6.0
  protection_a: 6.6
temperature:
  source: analog
  daq_resource: emulator:daq
  channel: 2
  every_n_periods: 10
logger:
  resource: emulator:logger
command:
  min_test_current_a: 0.0
  max_test_current_a: 5.0
  slew_a_per_s: 2000.0
emulator_control: emulator:control
