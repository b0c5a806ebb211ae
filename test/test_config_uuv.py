"""Configuration validation: every built-in config loads; each kind of bad input is rejected with
the key named; trial sections can be registered."""

import copy

import pytest
import yaml
from pydantic import BaseModel, ConfigDict

from hail_sim import config as C
from hail_msgs_py.configio import builtin_config_dir
from hail_msgs_py.units import to_si


def _yaml(kind, name):
    return yaml.safe_load((builtin_config_dir(kind) / f'{name}.yaml').read_text())


@pytest.fixture
def env(tmp_path):
    """Writable copies of a vehicle, a mission and a trial pointing at them."""
    veh = _yaml('vehicles', 'uuv_lwv')
    mis = _yaml('missions', 'uuv_3kt_12h')
    tri = _yaml('trials', 'uuv_lwv_3kt_12h')
    tri['vehicle'] = 'veh.yaml'
    tri['mission'] = 'mis.yaml'

    def load(veh=veh, mis=mis, tri=tri):
        (tmp_path / 'veh.yaml').write_text(yaml.safe_dump(veh))
        (tmp_path / 'mis.yaml').write_text(yaml.safe_dump(mis))
        (tmp_path / 'trial.yaml').write_text(yaml.safe_dump(tri))
        return C.load_trial(tmp_path / 'trial.yaml')

    return veh, mis, tri, load


def test_all_builtin_configs_load():
    names = sorted(p.stem for p in builtin_config_dir('trials').glob('uuv_*.yaml'))
    assert len(names) >= 6
    for n in names:
        rt = C.load_trial(n)
        assert rt.vehicle.pack.n_series == 7
    for n in ('uuv_lwv', 'uuv_mp'):
        v = C.load_vehicle(n)
        assert v.machine.ld == pytest.approx(11.4e-3)
        assert v.machine.inertia == pytest.approx(1.79e-4)
        assert v.drive.r_igbt == pytest.approx(2.2e-3)
        assert len(v.propeller.omega) == 18
    assert C.load_vehicle('uuv_lwv').seed_timing.sample_time == pytest.approx(12e-6)
    assert C.load_vehicle('uuv_mp').seed_timing.sample_time == pytest.approx(11e-6)
    assert C.load_mission('uuv_5kt_lwv').duration == 6 * 3600 + 20 * 60 + 18


def test_units():
    assert to_si('11 us', 's') == pytest.approx(11e-6)
    assert to_si('3 kn', 'm/s') == pytest.approx(1.5433, abs=1e-4)
    assert to_si('2.2 mohm', 'ohm') == pytest.approx(2.2e-3)
    assert to_si('12 h', 's') == 43200
    for bad, dim in (('3 V', 's'), (3.0, 's'), ('3 furlong', 'm'), ('fast', 'm/s')):
        with pytest.raises(ValueError):
            to_si(bad, dim)


def _expect(load, key, match=None, **kw):
    with pytest.raises(C.ConfigError) as ei:
        load(**kw)
    msg = str(ei.value)
    assert key in msg, msg
    if match:
        assert match in msg, msg
    return msg


def test_unknown_key_rejected(env):
    veh, mis, tri, load = env
    v = copy.deepcopy(veh)
    v['machine']['lx'] = '1 mH'
    _expect(load, 'machine.lx', 'unknown key', veh=v)
    m = copy.deepcopy(mis)
    m['speed'] = '3 kn'
    _expect(load, 'speed', 'unknown key', mis=m)
    t = copy.deepcopy(tri)
    t['sim']['stepsize'] = '11 us'
    _expect(load, 'sim.stepsize', 'unknown key', tri=t)
    t = copy.deepcopy(tri)
    t['benchh'] = {}
    _expect(load, 'benchh', tri=t)


def test_missing_value_rejected(env):
    veh, mis, tri, load = env
    v = copy.deepcopy(veh)
    del v['machine']['rs']
    _expect(load, 'machine.rs', 'missing', veh=v)
    m = copy.deepcopy(mis)
    del m['duration']
    _expect(load, 'duration', 'missing', mis=m)
    t = copy.deepcopy(tri)
    del t['sim']['io_period']
    _expect(load, 'sim.io_period', 'missing', tri=t)


def test_wrong_units_rejected(env):
    veh, mis, tri, load = env
    v = copy.deepcopy(veh)
    v['machine']['ld'] = '11.4 ohm'
    _expect(load, 'machine.ld', 'wrong unit', veh=v)
    v = copy.deepcopy(veh)
    v['drive']['bus_voltage'] = 168  # a bare number where a unit is needed
    _expect(load, 'drive.bus_voltage', 'needs a unit', veh=v)
    v = copy.deepcopy(veh)
    v['propeller']['omega']['unit'] = 'm/s'
    _expect(load, 'propeller.omega', 'wrong unit', veh=v)
    m = copy.deepcopy(mis)
    m['duration'] = '12 kn'
    _expect(load, 'duration', 'wrong unit', mis=m)
    t = copy.deepcopy(tri)
    t['sim']['switching_step'] = '11 uV'
    _expect(load, 'sim.switching_step', tri=t)


def test_out_of_range_rejected(env):
    veh, mis, tri, load = env
    v = copy.deepcopy(veh)
    v['pack']['initial_soc'] = 1.3
    _expect(load, 'pack.initial_soc', veh=v)
    v = copy.deepcopy(veh)
    v['machine']['rs'] = '-2.98 ohm'
    _expect(load, 'machine.rs', veh=v)
    v = copy.deepcopy(veh)
    v['machine']['poles'] = 5
    _expect(load, 'machine', 'even', veh=v)
    v = copy.deepcopy(veh)
    v['propeller']['torque']['values'] = v['propeller']['torque']['values'][:-1]
    _expect(load, 'propeller', 'same length', veh=v)
    m = copy.deepcopy(mis)
    m['soc_stop'] = 0.9
    _expect(load, 'mission.soc_stop', mis=m)
    m = copy.deepcopy(mis)
    m['payload_schedule'] = [{'load': 'laser', 'start': '0 s', 'end': '1 s'}]
    _expect(load, 'payload_schedule.0.load', mis=m)
    m = copy.deepcopy(mis)
    m['payload_schedule'] = [{'load': 'comm_gps', 'start': '10 s', 'end': '5 s'}]
    _expect(load, 'payload_schedule.0', 'end must be after start', mis=m)
    t = copy.deepcopy(tri)
    t['sim']['fidelity'] = 'exact'
    _expect(load, 'sim.fidelity', tri=t)
    v = copy.deepcopy(veh)
    v['pack']['init_term_voltage'] = '3.9 V'
    _expect(load, 'pack.init_term_voltage', 'disagrees', veh=v)


def test_step_too_large_for_switching_model(env):
    veh, mis, tri, load = env
    t = copy.deepcopy(tri)
    t['sim']['switching_step'] = '25 us'
    msg = _expect(load, 'sim.switching_step', 'too large for the switching model', tri=t)
    assert '20.4 us' in msg  # 0.2 A * 11.4 mH / ((2/3) 168 V)
    t = copy.deepcopy(tri)
    t['sim']['switching_step'] = '20 us'
    t['sim']['io_period'] = '1 ms'
    assert load(tri=t).trial.sim.switching_step == pytest.approx(20e-6)
    # a wider hysteresis band allows a larger step
    v = copy.deepcopy(veh)
    v['drive']['hysteresis_band'] = '0.5 A'
    t['sim']['switching_step'] = '25 us'
    assert load(veh=v, tri=t).trial.sim.switching_step == pytest.approx(25e-6)
    t = copy.deepcopy(tri)
    t['sim']['io_period'] = '5 us'
    _expect(load, 'sim.io_period', 'at least one plant step', tri=t)


def test_nothing_runs_on_invalid_input(env, tmp_path, capsys):
    from hail_sim import cli

    veh, mis, tri, load = env
    t = copy.deepcopy(tri)
    t['sim']['switching_step'] = '50 us'
    load_ok = False
    try:
        load(tri=t)
        load_ok = True
    except C.ConfigError:
        pass
    assert not load_ok
    out = tmp_path / 'out'
    rc = cli.main(['run', str(tmp_path / 'trial.yaml'), '--out', str(out), '--no-progress'])
    assert rc == 2
    assert 'sim.switching_step' in capsys.readouterr().err
    assert not out.exists()


def test_trial_sections_registry(env):
    veh, mis, tri, load = env
    t = copy.deepcopy(tri)
    t['bench'] = {'anything': 1}  # pre-registered, free-form until its owner registers a model
    assert load(tri=t).trial.section('bench') == {'anything': 1}
    # the supervisor's limits are validated with the trial (hail_msgs_py.limits)
    t['limits'] = {'temperature_max': '44 degC'}
    assert load(tri=t).trial.section('limits').temperature_max == 44.0
    t['limits'] = {'anything': 1}
    _expect(load, 'limits.anything: unknown key', tri=t)
    t['limits'] = {'temperature_max': '300 V'}
    _expect(load, 'limits.temperature_max', tri=t)

    class Timing(BaseModel):
        model_config = ConfigDict(extra='forbid')
        policy: str

    C.register_trial_section('timing_test', Timing)
    try:
        t = copy.deepcopy(tri)
        t['timing_test'] = {'policy': 'skip'}
        assert load(tri=t).trial.section('timing_test').policy == 'skip'
        t['timing_test'] = {'policy': 'skip', 'extra': 1}
        _expect(load, 'timing_test', tri=t)
    finally:
        C._TRIAL_SECTIONS.pop('timing_test')
    with pytest.raises(ValueError):
        C.register_trial_section('sim', Timing)


def test_overrides_and_fidelity_steps():
    rt = C.load_trial('uuv_mp_3kt_12h', overrides={'fidelity': 'averaged'})
    assert rt.fidelity == 'averaged'
    assert rt.step() == pytest.approx(1e-3)
    assert rt.io_period() == pytest.approx(10e-3)
    assert rt.step('switching') == pytest.approx(11e-6)
    assert rt.io_period('switching') == pytest.approx(1e-3)
