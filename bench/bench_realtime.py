"""1 kHz wake-up lateness of hail_msgs_py.realtime.DeadlineLoop, default vs real-time scheduling.

    python bench/bench_realtime.py [seconds]   # default 60 s per configuration

Each configuration runs in its own process (SCHED_FIFO and mlockall must not leak into this one).
"""

import json
import subprocess
import sys

CHILD = r'''
import json, sys
from hail_msgs_py.realtime import DeadlineLoop, request_realtime
seconds, rt = float(sys.argv[1]), sys.argv[2] == 'rt'
got = request_realtime(cpu=1) if rt else {'scheduler': 'default'}
loop = DeadlineLoop(1_000_000)
for _ in range(int(seconds * 1000)):
    loop.wait_next()
print(json.dumps({'got': got, 'stats': loop.stats()}))
'''


def main():
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 60.0
    print(f'1 kHz DeadlineLoop, {seconds:g} s per configuration')
    print('| configuration | p50 us | p99 us | p99.9 us | max us | overruns | missed periods |')
    print('|---|---|---|---|---|---|---|')
    for mode in ('default', 'rt'):
        out = subprocess.run([sys.executable, '-c', CHILD, str(seconds), mode], capture_output=True,
                             text=True, check=True)
        r = json.loads(out.stdout)
        s = r['stats']
        g = r['got']
        label = ('default scheduling' if mode == 'default' else
                 f"{g['scheduler']}, mlockall={g['mlockall']}, cpu {g['affinity']}, gc frozen")
        print(f"| {label} | {s['p50_us']:.1f} | {s['p99_us']:.1f} | {s['p999_us']:.1f} | "
              f"{s['max_us']:.1f} | {s['overruns']} | {s['missed_periods']} |")


if __name__ == '__main__':
    main()
