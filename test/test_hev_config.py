"""HEV configuration: the built-in vehicle, missions and trials load with the seed's values; each kind
of bad input is rejected with the key named; the switching step limit follows (2/3) V h/(sigma Ls)."""

import copy
import math

import pytest
import yaml

from hail_sim import cli
from hail_sim import config as C
from hail_msgs_py.configio import builtin_config_dir


def _yaml(kind, name):
    return yaml.safe_load((builtin_config_dir(kind) / f'{name}.yaml').read_text())


@pytest.fixture
def env(tmp_path):
    veh = _yaml('vehicles', 'hev')
    mis = _yaml('missions', 'hev_udds')
    tri = _yaml('trials', 'hev_udds')
    tri['vehicle'] = 'veh.yaml'
    tri['mission'] = 'mis.yaml'

    def load(veh=veh, mis=mis, tri=tri):
        (tmp_path / 'veh.yaml').write_text(yaml.safe_dump(veh))
        (tmp_path / 'mis.yaml').write_text(yaml.safe_dump(mis))
        (tmp_path / 'trial.yaml').write_text(yaml.safe_dump(tri))
        return C.load_trial(tmp_path / 'trial.yaml')

    return veh, mis, tri, load


def _expect(load, key, match=None, **kw):
    with pytest.raises(C.ConfigError) as ei:
        load(**kw)
    msg = str(ei.value)
    assert key in msg, msg
    if match:
        assert match in msg, msg
    return msg


def test_builtin_hev_configs_load():
    for name, dur in (('hev_udds', 1369.0), ('hev_hwfet', 765.0), ('hev_us06', 600.0), ('hev_ftp75', 2474.0)):
        rt = C.load_trial(name)
        assert rt.vehicle.kind == 'hev_vehicle' and rt.mission.kind == 'hev_mission'
        assert rt.mission.duration == dur
        assert rt.step('switching') == pytest.approx(10e-6)
    v = C.load_vehicle('hev')
    assert (v.body.c_drag, v.body.frontal_area, v.body.mass) == (0.28, 2.0, 1295.0)  # seed table 3.1
    assert (v.pack.n_series, v.pack.m_parallel) == (99, 23)  # 2277 cells
    assert v.pack.n_series * v.pack.m_parallel * 7232.36 * 3.7 / 3.6e6 == pytest.approx(16.85, rel=0.01)
    assert v.machine.base_speed == pytest.approx(1800 * math.pi / 30)
    assert v.machine.lm == pytest.approx(5.88e-3) and v.machine.rr == pytest.approx(38.6e-3)
    # the UUV configs are untouched by the dispatch
    assert C.load_vehicle('uuv_lwv').kind == 'uuv_vehicle'
    assert C.load_trial('uuv_lwv_5kt').mission.kind == 'uuv_mission'


def test_switching_step_limit_from_the_overshoot():
    """The hysteresis overshoot (2/3) V h / (sigma Ls) at the full-charge pack voltage must stay
    under the band: 10.3 A at 10 us for the 15 A band, and the limit is 14.55 us."""
    v = C.load_vehicle('hev')
    ls = 0.136e-3 + 5.88e-3
    sigma_ls = ls - 5.88e-3**2 / ls
    vmax = 99 * 4.2
    assert (2 / 3) * vmax * 10e-6 / sigma_ls == pytest.approx(10.3, abs=0.05)
    assert C.switching_step_limit(v) == pytest.approx(15.0 * sigma_ls / ((2 / 3) * vmax), rel=1e-12)
    assert 11e-6 < C.switching_step_limit(v) < 15e-6


def test_unknown_keys_rejected(env):
    veh, mis, tri, load = env
    v = copy.deepcopy(veh)
    v['machine']['lx'] = '1 mH'
    _expect(load, 'machine.lx', 'unknown key', veh=v)
    v = copy.deepcopy(veh)
    v['transmission']['clutch'] = True
    _expect(load, 'transmission.clutch', 'unknown key', veh=v)
    m = copy.deepcopy(mis)
    m['speed'] = '3 kn'
    _expect(load, 'speed', 'unknown key', mis=m)


def test_missing_values_rejected(env):
    veh, mis, tri, load = env
    v = copy.deepcopy(veh)
    del v['body']['mass']
    _expect(load, 'body.mass', 'missing', veh=v)
    v = copy.deepcopy(veh)
    del v['brakes']
    _expect(load, 'brakes', 'missing', veh=v)
    m = copy.deepcopy(mis)
    del m['cycle']
    _expect(load, 'cycle', 'missing', mis=m)


def test_wrong_units_rejected(env):
    veh, mis, tri, load = env
    v = copy.deepcopy(veh)
    v['body']['mass'] = '1295 V'
    _expect(load, 'body.mass', 'wrong unit', veh=v)
    v = copy.deepcopy(veh)
    v['transmission']['upshift_speed'] = 3000  # a bare number where a speed is needed
    _expect(load, 'transmission.upshift_speed', 'needs a unit', veh=v)
    v = copy.deepcopy(veh)
    v['machine']['lm'] = '5.88 mohm'
    _expect(load, 'machine.lm', 'wrong unit', veh=v)


def test_out_of_range_and_inconsistent_rejected(env):
    veh, mis, tri, load = env
    v = copy.deepcopy(veh)
    v['body']['c_drag'] = 5.0
    _expect(load, 'body.c_drag', veh=v)
    v = copy.deepcopy(veh)
    v['transmission']['efficiencies'] = [0.97, 0.98]
    _expect(load, 'transmission', 'same length', veh=v)
    v = copy.deepcopy(veh)
    v['transmission']['ratios'] = [2.8, 3.0, 1.0]
    _expect(load, 'transmission', 'strictly decreasing', veh=v)
    v = copy.deepcopy(veh)
    v['transmission']['downshift_speed'] = '2000 rpm'  # 3000 * 1.6/2.8 = 1714 rpm: hunting
    _expect(load, 'transmission', 'hunt', veh=v)
    v = copy.deepcopy(veh)
    v['machine']['base_speed'] = '7000 rpm'
    _expect(load, 'machine', 'base_speed', veh=v)
    v = copy.deepcopy(veh)
    v['drive']['current_limit'] = '50 A'  # below the 76.5 A magnetising current
    _expect(load, 'drive.current_limit', veh=v)
    v = copy.deepcopy(veh)
    v['pack']['init_term_voltage'] = '3.9 V'
    _expect(load, 'pack.init_term_voltage', veh=v)
    m = copy.deepcopy(mis)
    m['cycle'] = 'nedc'
    _expect(load, 'cycle', 'no drive cycle', mis=m)
    m = copy.deepcopy(mis)
    m['soc_stop'] = 0.9
    _expect(load, 'mission.soc_stop', mis=m)
    # US06 reaches 129 km/h: 4850 rpm in top gear, above a 4000 rpm machine
    v = copy.deepcopy(veh)
    v['machine']['max_speed'] = '4000 rpm'
    m = copy.deepcopy(mis)
    m['cycle'] = 'us06'
    _expect(load, 'mission.cycle', 'max_speed', veh=v, mis=m)


def test_step_too_large_and_kind_mismatch_rejected(env, tmp_path):
    veh, mis, tri, load = env
    t = copy.deepcopy(tri)
    t['sim']['switching_step'] = '15 us'
    msg = _expect(load, 'sim.switching_step', 'too large', tri=t)
    assert '14.6 us' in msg
    t['sim']['switching_step'] = '14 us'
    t['sim']['io_period'] = '0.994 ms'  # 71 steps
    assert load(tri=t).step('switching') == pytest.approx(14e-6)
    v = copy.deepcopy(veh)
    v['drive']['hysteresis_band'] = '8 A'  # below the 10.3 A overshoot at 10 us
    _expect(load, 'sim.switching_step', 'too large', veh=v)
    uuv_mission = _yaml('missions', 'uuv_3kt_12h')
    _expect(load, 'mission', 'cannot run on a hev_vehicle', mis=uuv_mission)


def test_cli_validate_and_reject(env, tmp_path, capsys):
    veh, mis, tri, load = env
    assert cli.main(['validate', 'hev_udds']) == 0
    assert 'hev_udds' in capsys.readouterr().out
    v = copy.deepcopy(veh)
    v['body']['grade'] = 0.5
    load_path = tmp_path / 'trial.yaml'
    (tmp_path / 'veh.yaml').write_text(yaml.safe_dump(v))
    (tmp_path / 'mis.yaml').write_text(yaml.safe_dump(mis))
    load_path.write_text(yaml.safe_dump(tri))
    assert cli.main(['run', str(load_path), '--out', str(tmp_path / 'o')]) == 2
    assert 'body.grade' in capsys.readouterr().err
    assert not (tmp_path / 'o').exists()
