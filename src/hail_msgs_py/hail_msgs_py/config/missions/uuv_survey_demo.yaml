# Demonstration survey (not a seed case): transit at 5 kn, survey at 3 kn with sonar and mapping,
# periodic comm/GPS fixes, a payload drop, then return at 4 kn.
kind: uuv_mission
name: uuv_survey_demo
duration: 4 h
soc_stop: 0.2
speed_profile:
  time: {unit: min, values: [0, 30, 35, 185, 190]}
  speed: {unit: kn, values: [5, 5, 3, 3, 4]}
  interpolation: linear
payload_schedule:
  - {load: passive_sonar, start: 0 s, end: 4 h}
  - {load: active_sonar, start: 35 min, end: 185 min}
  - {load: floor_mapping, start: 35 min, end: 185 min}
  - {load: ocean_characterization, start: 35 min, end: 185 min}
  - {load: comm_gps, start: 0 s, end: 2 min, repeat_every: 30 min}
  - {load: payload_deployment, start: 110 min, end: 112 min}
