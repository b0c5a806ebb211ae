"""Instrument drivers: SCPI and BK 8500 DC loads, SCPI DC supplies, analog I/O, temperature."""
