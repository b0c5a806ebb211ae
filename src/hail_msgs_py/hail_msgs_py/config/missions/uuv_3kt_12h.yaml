# Seed table 4.3: 3-knot 12-hour mission (1.54 m/s), SOC window 0.85 -> 0.2. The seed reports no
# payload schedule for its validation runs: only the 20 W control power is on.
kind: uuv_mission
name: uuv_3kt_12h
duration: 12 h
soc_stop: 0.2
speed_profile:
  time: {unit: s, values: [0]}
  speed: {unit: kn, values: [3]}
payload_schedule: []
