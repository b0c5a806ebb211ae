# Seed table 4.2, man-portable vehicle: the 5-knot "6 h" run lasted 6:05:08 (21908 s).
kind: uuv_mission
name: uuv_5kt_mp
duration: 21908 s
soc_stop: 0.2
speed_profile:
  time: {unit: s, values: [0]}
  speed: {unit: kn, values: [5]}
payload_schedule: []
