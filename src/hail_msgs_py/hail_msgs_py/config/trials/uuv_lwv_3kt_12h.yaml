# Seed table 4.3, lwv: 3 kn for 12 h. Switching plant at the seed's 11 us step by default;
# `--fidelity averaged` runs the averaged plant (ideal current-regulated inverter, 1 ms step).
kind: trial
name: uuv_lwv_3kt_12h
vehicle: uuv_lwv
mission: uuv_3kt_12h
sim:
  fidelity: switching
  switching_step: 11 us
  averaged_step: 1 ms
  io_period: 1 ms
  averaged_io_period: 10 ms
  battery_source: internal
output:
  dir: out/uuv_lwv_3kt_12h
  decimation_period: 1 s
  plots: true
