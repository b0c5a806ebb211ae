"""Set-and-measure round trip through pyvisa-py to the bench emulator (TCP and pty).

    .venv/bin/python bench/bench_bridge_roundtrip.py [--n 5000] [--json out.json]

Starts ``hail-bench`` (ideal imperfections, no latency), opens the load with the production
driver (``ScpiLoad`` over ``VisaTransport``), and times ``set_and_measure`` -- one compound
message ``CURR x;:MEAS:VOLT?;:MEAS:CURR?`` and its reply -- plus, for reference, ``*IDN?`` through
pyvisa and the same compound over a bare socket. Goal (issue 5): median < 0.2 ms, p99 < 1 ms
on loopback TCP.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import time


def stats(ts: list[float]) -> dict:
    ts = sorted(ts)
    n = len(ts)
    return {'n': n, 'median_ms': ts[n // 2] * 1e3, 'p99_ms': ts[int(n * 0.99)] * 1e3,
            'max_ms': ts[-1] * 1e3, 'mean_ms': statistics.fmean(ts) * 1e3}


def start_emulator():
    p = subprocess.Popen([sys.executable, '-m', 'hail_hw_bridge.emulator'],
                         stdout=subprocess.PIPE, text=True)
    line = p.stdout.readline()
    if not line:
        p.kill()
        raise SystemExit('emulator did not start')
    return p, json.loads(line)['endpoints']


def time_it(fn, n: int, warm: int = 200) -> dict:
    for i in range(warm):
        fn(i)
    ts = []
    pc = time.perf_counter
    for i in range(n):
        t0 = pc()
        fn(i)
        ts.append(pc() - t0)
    return stats(ts)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('--n', type=int, default=5000)
    ap.add_argument('--json')
    args = ap.parse_args(argv)
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), '..', 'src', 'hail_hw_bridge'))
    from hail_hw_bridge.drivers.scpi import ScpiLink
    from hail_hw_bridge.drivers.scpi_load import ScpiLoad
    from hail_hw_bridge.interfaces import LoadLimits
    from hail_hw_bridge.transport import VisaTransport

    proc, ep = start_emulator()
    results = {}
    try:
        currents = [1.0 + 0.01 * (i % 50) for i in range(64)]
        for kind, res in (('tcp', f"TCPIP::127.0.0.1::{ep['load']['tcp']}::SOCKET"),
                          ('pty', f"ASRL{ep['load']['pty']}::INSTR")):
            tr = VisaTransport(res, timeout_s=2.0)
            load = ScpiLoad(ScpiLink(tr), 'n3300a')
            load.identify()
            load.configure(LoadLimits(current_range_a=6.0))
            load.set_input(True)
            results[f'{kind}_set_and_measure'] = time_it(
                lambda i, ld=load: ld.set_and_measure(currents[i & 63]), args.n)
            results[f'{kind}_idn_pyvisa'] = time_it(lambda i, ld=load: ld.link.query('*IDN?'),
                                                    args.n)
            load.safe_state()
            load.close()
        s = socket.create_connection(('127.0.0.1', ep['load']['tcp']))
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        msg = b'CURR 1.0000;:MEAS:VOLT?;:MEAS:CURR?\n'

        def raw(_i):
            s.sendall(msg)
            buf = b''
            while not buf.endswith(b'\n'):
                buf += s.recv(4096)
        s.sendall(b'INP ON\n')
        results['tcp_set_and_measure_raw_socket'] = time_it(raw, args.n)
        s.sendall(b'INP OFF\n')
        s.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(10)
    results['host'] = {'cpus': os.cpu_count(), 'load_avg': os.getloadavg()}
    for k, v in results.items():
        if 'median_ms' in v:
            print(f"{k:34s} median {v['median_ms']:.3f} ms  p99 {v['p99_ms']:.3f} ms  "
                  f"max {v['max_ms']:.2f} ms  (n={v['n']})")
    print(f"load average {results['host']['load_avg']}")
    if args.json:
        with open(args.json, 'w') as f:
            json.dump(results, f, indent=2)
    return 0


if __name__ == '__main__':
    sys.exit(main())
