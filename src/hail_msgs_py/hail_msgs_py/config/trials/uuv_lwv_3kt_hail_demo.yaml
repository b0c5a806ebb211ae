# The main job (make demo): the light-weight vehicle's 3-knot demo mission as a HAIL trial on the
# emulated bench: the seed's switching plant at 11 us, a 10 ms lockstep I/O period (909 plant steps),
# the 5-cell test pack in hail-bench standing in for the 7s x 111p pack.
kind: trial
name: uuv_lwv_3kt_hail_demo
description: LWV 3 kn demo mission, HAIL on the emulated bench (lockstep)
vehicle: uuv_lwv
mission: uuv_3kt_demo
sim:
  fidelity: switching
  switching_step: 11 us
  averaged_step: 1 ms
  io_period: 10 ms
  averaged_io_period: 10 ms
  battery_source: internal
output:
  dir: out/hail_demo
  decimation_period: 0.1 s
  plots: true
