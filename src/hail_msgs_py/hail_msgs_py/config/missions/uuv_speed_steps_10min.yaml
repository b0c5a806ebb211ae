# Ten minutes of speed steps and payload switching (not a seed case): the block-streamed 1 kHz
# trial's comparison against lockstep (#15) needs a mission long enough for the done-when's 10 min
# and current steps large enough that a one-block voltage delay could show in the energy.
kind: uuv_mission
name: uuv_speed_steps_10min
duration: 10 min
soc_stop: 0.2
speed_profile:
  time: {unit: s, values: [0, 120, 125, 240, 245, 360, 365, 480, 485]}
  speed: {unit: kn, values: [3, 3, 5, 5, 2, 2, 4, 4, 3]}
  interpolation: linear
payload_schedule:
  - {load: passive_sonar, start: 0 s, end: 10 min}
  - {load: active_sonar, start: 150 s, end: 330 s}
  - {load: comm_gps, start: 60 s, end: 80 s, repeat_every: 200 s}
  - {load: payload_deployment, start: 420 s, end: 440 s}
