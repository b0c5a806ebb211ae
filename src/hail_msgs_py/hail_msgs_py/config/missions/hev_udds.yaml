# One UDDS drive cycle (config/cycles; FTP-75 is built in code from the UDDS).
kind: hev_mission
name: hev_udds
cycle: udds
repeat: 1
soc_stop: 0.2
