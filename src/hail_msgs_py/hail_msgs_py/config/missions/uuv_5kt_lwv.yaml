# Seed table 4.2, light-weight vehicle: the 5-knot "6 h" run lasted 6:20:18 (22818 s).
kind: uuv_mission
name: uuv_5kt_lwv
duration: 22818 s
soc_stop: 0.2
speed_profile:
  time: {unit: s, values: [0]}
  speed: {unit: kn, values: [5]}
payload_schedule: []
