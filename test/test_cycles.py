"""Drive cycles: the shipped EPA schedules (with their licence), FTP-75 built in code, CSV checks."""

import numpy as np
import pytest

from hail_msgs_py.configio import builtin_config_dir
from hail_sim.cycles import ftp75, load_cycle, read_cycle_csv


def test_shipped_with_licence_and_notice():
    d = builtin_config_dir('cycles')
    for f in ('udds.csv', 'hwfet.csv', 'us06.csv', 'LICENSE-fastsim', 'NOTICE-fastsim'):
        assert (d / f).is_file()
    assert 'Alliance for Sustainable Energy' in (d / 'NOTICE-fastsim').read_text()
    assert 'Apache License' in (d / 'LICENSE-fastsim').read_text()


def test_udds():
    u = load_cycle('udds')
    assert len(u.time) == 1370 and u.duration == 1369.0
    assert np.all(np.diff(u.time) == 1.0)
    assert u.distance_m == pytest.approx(11990, abs=5)  # 7.45 mi
    assert u.max_speed * 3.6 == pytest.approx(91.25, abs=0.05)  # 56.7 mph
    assert u.time[np.argmax(u.speed > 0)] == 21.0  # first motion
    ph1 = u.time <= 505
    assert np.trapezoid(u.speed[ph1], u.time[ph1]) == pytest.approx(5780, abs=10)
    assert u.distance_m / u.duration * 3600 / 1609.344 == pytest.approx(19.6, abs=0.1)  # mean mph
    assert np.all(u.grade == 0.0)


@pytest.mark.parametrize(
    'name, dur, km, vmax', [('hwfet', 765, 16.507, 96.40), ('us06', 600, 12.888, 129.23)]
)
def test_hwfet_us06(name, dur, km, vmax):
    c = load_cycle(name)
    assert c.duration == dur
    assert c.distance_m / 1000 == pytest.approx(km, abs=0.002)
    assert c.max_speed * 3.6 == pytest.approx(vmax, abs=0.02)


def test_ftp75_built_in_code():
    f = ftp75()
    u = load_cycle('udds')
    assert f.duration == 1369 + 600 + 505
    assert f.distance_m / 1000 == pytest.approx(17.77, abs=0.01)
    soak = (f.time > 1369) & (f.time < 1969)
    assert np.all(f.speed[(f.time >= 1369) & (f.time <= 1969)] == 0.0) and not np.any(soak & (f.speed > 0))
    hot = f.time >= 1969
    assert np.array_equal(f.speed[hot], u.speed[u.time <= 505])
    assert np.all(np.diff(f.time) > 0)
    assert load_cycle('FTP75').distance_m == f.distance_m


def test_repeat_and_csv_checks(tmp_path):
    u = load_cycle('udds')
    r = u.repeated(3)
    assert r.duration == 3 * 1369 and r.distance_m == pytest.approx(3 * u.distance_m, rel=1e-12)
    p = tmp_path / 'c.csv'
    p.write_text('cycSecs,cycMps\n0,0\n1,2\n3,0\n')
    c = load_cycle(p)
    assert c.distance_m == pytest.approx(3.0) and np.all(c.grade == 0.0)
    p.write_text('cycSecs,cycMps\n0,0\n2,1\n1,0\n')
    with pytest.raises(ValueError, match='increase'):
        read_cycle_csv(p)
    p.write_text('cycSecs,cycMps\n0,0\n1,-1\n')
    with pytest.raises(ValueError, match='cycMps'):
        read_cycle_csv(p)
    p.write_text('t,v\n0,0\n')
    with pytest.raises(ValueError, match='columns'):
        read_cycle_csv(p)
    with pytest.raises(FileNotFoundError):
        load_cycle('nedc')
