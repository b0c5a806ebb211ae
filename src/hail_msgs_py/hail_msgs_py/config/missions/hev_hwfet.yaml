# One HWFET drive cycle (config/cycles; FTP-75 is built in code from the UDDS).
kind: hev_mission
name: hev_hwfet
cycle: hwfet
repeat: 1
soc_stop: 0.2
