# Two-minute demonstration: start from rest, 3 kn, comm/GPS fix and passive sonar on.
kind: uuv_mission
name: uuv_3kt_demo
duration: 2 min
soc_stop: 0.2
speed_profile:
  time: {unit: s, values: [0]}
  speed: {unit: kn, values: [3]}
payload_schedule:
  - {load: passive_sonar, start: 30 s, end: 2 min}
  - {load: comm_gps, start: 60 s, end: 80 s}
