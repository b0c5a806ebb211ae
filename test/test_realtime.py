"""Real-time pacing core: absolute deadlines, missed periods, lateness statistics, overrun policy."""

import json
import subprocess
import sys
import time

import pytest

from hail_msgs_py.realtime import DeadlineLoop, LatenessHistogram, OverrunPolicy, Tick

MS = 1_000_000


def test_deadlines_are_absolute_and_never_drift():
    loop = DeadlineLoop(MS)
    ticks = [loop.wait_next() for _ in range(300)]
    for t in ticks:
        assert t.deadline_ns == loop.epoch_ns + t.index * MS  # exact integer arithmetic
        assert t.woke_ns >= t.deadline_ns
    # wall time spent matches the deadlines, not the sum of sleeps
    assert ticks[-1].woke_ns - loop.epoch_ns >= ticks[-1].index * MS
    s = loop.stats()
    assert s['count'] == 300
    # generous bound (a 10x regression, not a timing assertion): median wake-up within 2 ms
    assert s['p50_us'] < 2000


def test_overrunning_body_skips_and_counts_missed_periods():
    loop = DeadlineLoop(MS)
    first = loop.wait_next()
    time.sleep(0.0055)  # the body overran by more than five periods
    t = loop.wait_next()
    assert t.missed >= 4 and t.index == first.index + 1 + t.missed
    assert loop.missed_periods == t.missed and loop.overruns >= 1
    nxt = loop.wait_next()
    assert nxt.index == t.index + 1 + nxt.missed


def test_histogram_quantiles_within_a_bin():
    h = LatenessHistogram()
    for us in range(1, 1001):
        h.add(us * 1000)
    s = h.summary()
    assert s['count'] == 1000 and s['max_us'] == 1000
    assert s['p50_us'] == pytest.approx(500, rel=0.13)  # 20 bins per decade: 12 % wide
    assert s['p99_us'] == pytest.approx(990, rel=0.13)
    assert s['mean_us'] == pytest.approx(500.5)
    assert len(h.counts) == len(h.edges_ns) + 1  # fixed memory, whatever the count


def _tick(i, late_ms=0.0, missed=0):
    return Tick(i, i * MS, i * MS + int(late_ms * MS), int(late_ms * MS), missed)


def _loop():
    return DeadlineLoop(MS, epoch_ns=0)


def test_policy_continue_hold_trip_and_grace():
    loop = _loop()
    assert OverrunPolicy('continue', grace_ns=0).decide(_tick(5000, late_ms=30), loop) == 'run'
    hold = OverrunPolicy('hold', grace_ns=0)
    assert hold.decide(_tick(5000, late_ms=0.2), loop) == 'run'
    assert hold.decide(_tick(5001, late_ms=2), loop) == 'hold'
    trip = OverrunPolicy('trip', max_consecutive=3, trip_lateness_ns=20 * MS, grace_ns=100 * MS)
    assert trip.decide(_tick(50, late_ms=30), loop) == 'run'  # inside the startup grace
    assert trip.decide(_tick(500, late_ms=2), loop) == 'hold'
    assert trip.decide(_tick(501, late_ms=2), loop) == 'hold'
    assert trip.decide(_tick(502, late_ms=2), loop) == 'trip'
    assert '3 consecutive overruns' in trip.tripped_reason
    big = OverrunPolicy('trip', trip_lateness_ns=20 * MS, grace_ns=0)
    assert big.decide(_tick(600, late_ms=25), loop) == 'trip' and 'late by 25.000 ms' in big.tripped_reason
    assert big.decide(_tick(700, missed=30), loop) == 'trip'
    with pytest.raises(ValueError, match='continue, hold or trip'):
        OverrunPolicy('skip')


def test_request_realtime_reports_what_it_got():
    code = ('import json; '
            'from hail_msgs_py.realtime import request_realtime, release_realtime, DeadlineLoop; '
            'got = request_realtime(cpu=0); loop = DeadlineLoop(1_000_000); '
            '[loop.wait_next() for _ in range(100)]; release_realtime(); '
            'print(json.dumps({"got": got, "stats": loop.stats()}))')
    res = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert set(out['got']) >= {'scheduler', 'affinity', 'mlockall', 'gc', 'clock_nanosleep'}
    assert out['got']['affinity'] == [0]
    assert out['got']['scheduler'].startswith(('SCHED_FIFO', 'SCHED_OTHER'))
    assert out['stats']['count'] == 100
