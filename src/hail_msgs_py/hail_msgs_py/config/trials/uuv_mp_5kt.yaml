# Seed table 4.2, mp: 5 kn for the seed's run length.
kind: trial
name: uuv_mp_5kt
vehicle: uuv_mp
mission: uuv_5kt_mp
sim:
  fidelity: switching
  switching_step: 11 us
  averaged_step: 1 ms
  io_period: 1 ms
  averaged_io_period: 10 ms
  battery_source: internal
output:
  dir: out/uuv_mp_5kt
  decimation_period: 1 s
  plots: true
