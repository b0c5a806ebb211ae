# Seed table 4.4 as a HAIL trial: the light-weight vehicle's 3-knot 12-hour mission on the
# emulated bench in lockstep. Averaged plant (1 ms steps) and a 0.5 s I/O period: 86 400 bench
# exchanges, so the 12 h trial runs in minutes (bench/bench_trial.py); the mission is steady, so a
# 0.5 s current hold loses nothing (the seed's own logger sampled every 2 s).
kind: trial
name: uuv_lwv_3kt_12h_hail
description: LWV 3 kn 12 h (seed table 4.4), HAIL on the emulated bench
vehicle: uuv_lwv
mission: uuv_3kt_12h
sim:
  fidelity: averaged
  switching_step: 11 us
  averaged_step: 1 ms
  io_period: 1 ms
  averaged_io_period: 500 ms
  battery_source: internal
output:
  dir: out/lwv_3kt_12h_hail
  decimation_period: 10 s
  plots: true
