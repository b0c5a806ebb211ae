# One FTP75 drive cycle (config/cycles; FTP-75 is built in code from the UDDS).
kind: hev_mission
name: hev_ftp75
cycle: ftp75
repeat: 1
soc_stop: 0.2
