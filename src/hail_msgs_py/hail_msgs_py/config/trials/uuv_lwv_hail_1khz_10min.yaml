# Block-streamed realtime at 1 kHz for 10 minutes (#15 done-when): the averaged plant at a 1 ms step
# and I/O period on a mission of speed steps and payload switching, blocks of 10 samples. Its
# lockstep run (one exchange a sample) is the reference.
kind: trial
name: uuv_lwv_hail_1khz_10min
description: LWV speed steps for 10 min, HAIL at 1 kHz sampling, block-streamed in realtime
vehicle: uuv_lwv
mission: uuv_speed_steps_10min
sim:
  fidelity: averaged
  switching_step: 11 us
  averaged_step: 1 ms
  io_period: 1 ms
  averaged_io_period: 1 ms
  block_samples: 10
  battery_source: internal
output:
  dir: out/hail_1khz_10min
  decimation_period: 0.1 s
  plots: true
