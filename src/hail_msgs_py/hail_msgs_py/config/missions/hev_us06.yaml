# One US06 drive cycle (config/cycles; FTP-75 is built in code from the UDDS).
kind: hev_mission
name: hev_us06
cycle: us06
repeat: 1
soc_stop: 0.2
