# Demonstration: light-weight vehicle on the survey mission with payload loads.
kind: trial
name: uuv_lwv_survey_demo
vehicle: uuv_lwv
mission: uuv_survey_demo
sim:
  fidelity: switching
  switching_step: 11 us
  averaged_step: 1 ms
  io_period: 1 ms
  averaged_io_period: 10 ms
  battery_source: internal
output:
  dir: out/uuv_lwv_survey_demo
  decimation_period: 1 s
  plots: true
