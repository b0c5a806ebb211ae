# Seed table 4.2, lwv: 5 kn for the seed's run length.
kind: trial
name: uuv_lwv_5kt
vehicle: uuv_lwv
mission: uuv_5kt_lwv
sim:
  fidelity: switching
  switching_step: 11 us
  averaged_step: 1 ms
  io_period: 1 ms
  averaged_io_period: 10 ms
  battery_source: internal
output:
  dir: out/uuv_lwv_5kt
  decimation_period: 1 s
  plots: true
