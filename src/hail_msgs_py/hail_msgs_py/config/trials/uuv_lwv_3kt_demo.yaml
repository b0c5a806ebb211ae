# Short demonstration (make demo): the light-weight vehicle's 3-knot mission, first 2 minutes of the
# survey profile at the seed's 11 us switching step.
kind: trial
name: uuv_lwv_3kt_demo
vehicle: uuv_lwv
mission: uuv_3kt_demo
sim:
  fidelity: switching
  switching_step: 11 us
  averaged_step: 1 ms
  io_period: 1 ms
  averaged_io_period: 10 ms
  battery_source: internal
output:
  dir: out/demo
  decimation_period: 0.1 s
  plots: true
