"""UUV plant: PMSM steady state, energy balance, fidelity agreement, resume, external voltage, blow-up."""

import math

import numpy as np
import pytest

from hail_sim import uuv_kernel as K
from hail_sim.battery import X_SOC
from hail_sim.config import load_trial
from hail_sim.plant_base import SimulationError
from hail_sim.vehicles import make_plant


@pytest.fixture(scope='module')
def lwv():
    return load_trial('uuv_lwv_3kt_12h')


@pytest.fixture(scope='module')
def mp5():
    return load_trial('uuv_mp_5kt')


def _hold(plant, torque_cmd, omega_m):
    """Open the speed loop (kp = ki = 0: the integrator is the torque command) and lock the rotor
    speed (huge inertia) so that the drive runs at a chosen operating point."""
    plant.P[K.P_KP] = 0.0
    plant.P[K.P_KI] = 0.0
    plant.P[K.P_J] = 1e12
    plant.X[K.X_INT] = torque_cmd
    plant.X[K.X_WM] = omega_m


def test_pmsm_steady_state_torque_and_power(lwv):
    """Hysteresis-regulated PMSM at a locked speed: mean iq = Te*/(1.5 (P/2) lambda), id ~ 0, mean
    torque = Te*, and the bus power equals the analytic steady state (shaft + copper + conduction)."""
    te_ref, wm = 0.9, 200.0  # below the field-weakening speed
    p = make_plant(lwv, 'switching')
    _hold(p, te_ref, wm)
    p.advance_io_period(20)  # settle the current loop
    iq_ref = te_ref / (1.5 * 2 * 0.156)
    out = p.advance_io_period(400)
    # per-step means over the whole window from the energy accumulators
    e0 = p.energies()
    out = p.advance_io_period(400)
    e1 = p.energies()
    t_win = 400 * p.io_period
    p_shaft = (e1['shaft_j'] - e0['shaft_j']) / t_win
    p_cu = (e1['copper_loss_j'] - e0['copper_loss_j']) / t_win
    p_inv = (e1['inverter_loss_j'] - e0['inverter_loss_j']) / t_win
    # mean torque = (3/2)(P/2) lambda <iq>, and <iq> tracks iq* within the hysteresis asymmetry
    assert p_shaft / wm == pytest.approx(1.5 * 2 * 0.156 * np.mean(out['iq']), rel=2e-3)
    assert p_shaft / wm == pytest.approx(te_ref, rel=0.02)
    assert np.mean(out['iq']) == pytest.approx(iq_ref, rel=0.02)
    assert abs(np.mean(out['id'])) < 0.05
    # copper: 1.5 rs I^2 plus hysteresis ripple (band 0.2 A) on top
    p_cu_dc = 1.5 * 2.98 * iq_ref**2
    p_cu_mean = 1.5 * 2.98 * (np.mean(out['iq']) ** 2 + np.mean(out['id']) ** 2)
    assert p_cu_mean * 0.99 <= p_cu < p_cu_mean * 1.05
    # conduction: 3 phases x (V_f 2 I / pi + R I^2 / 2)
    p_inv_th = 3 * (1.0 * 2 * iq_ref / math.pi + 0.5 * 2.2e-3 * iq_ref**2)
    assert p_inv == pytest.approx(p_inv_th, rel=0.03)
    p_bus = np.mean(out['p_bus'])
    assert p_bus == pytest.approx(p_shaft + p_cu + p_inv, rel=2e-3)
    # the averaged plant at the same operating point
    a = make_plant(lwv, 'averaged')
    _hold(a, te_ref, wm)
    oa = a.advance_io_period(10)
    assert oa['iq'][-1] == pytest.approx(iq_ref, rel=1e-12)
    assert oa['p_bus'][-1] == pytest.approx(te_ref * wm + p_cu_dc + p_inv_th, rel=1e-9)
    # switching at the averaged plant's losses, scaled to its own (slightly lower) mean torque
    k = p_shaft / (te_ref * wm)
    assert p_bus == pytest.approx(te_ref * wm * k + p_cu_dc * k * k + p_inv_th * k, rel=0.01)


def test_current_limit_and_torque_limit(lwv):
    p = make_plant(lwv, 'switching')
    p.P[K.P_KP] = 50.0  # an aggressive speed loop from rest saturates the torque command
    out = p.advance_io_period(500)
    assert np.max(out['torque_cmd']) == pytest.approx(3.0)
    assert np.max(np.abs(out['iq'])) < 3.0 / (1.5 * 2 * 0.156) + 0.3
    p.P[K.P_IMAX] = 2.0  # a tighter switch current limit clamps iq*
    out = p.advance_io_period(200)
    assert np.max(out['iq']) < 2.0 + 0.25


@pytest.mark.parametrize('fidelity', ['switching', 'averaged'])
def test_energy_balance(lwv, fidelity):
    p = make_plant(lwv, fidelity)
    n = int(round(20.0 / p.io_period))
    p.advance_io_period(n)
    e = p.energies()
    # battery terminal = motor bus + boost conduction losses + control/payload loads (per period, exact)
    assert e['battery_j'] == pytest.approx(e['bus_j'] + e['boost_loss_j'] + e['aux_j'], rel=1e-9)
    # motor bus = shaft + copper + inverter conduction (+ magnetic energy stored, 0.75 L I^2)
    w_mag = 0.75 * 11.4e-3 * (p.X[K.X_IQ] ** 2 + p.X[K.X_ID] ** 2)
    assert e['bus_j'] == pytest.approx(
        e['shaft_j'] + e['copper_loss_j'] + e['inverter_loss_j'] + w_mag, rel=2e-4
    )
    # shaft = propeller load + rotor kinetic energy
    w_kin = 0.5 * 1.79e-4 * p.X[K.X_WM] ** 2
    assert e['shaft_j'] == pytest.approx(e['propeller_j'] + w_kin, rel=1e-3)
    # charge: coulomb counting of the pack
    soc = p.X[K.X_CELL + X_SOC]
    assert (0.85 - soc) * 7232.36 * 111 == pytest.approx(e['charge_c'], rel=1e-9)


def _steady(rt, fidelity, seconds):
    p = make_plant(rt, fidelity)
    n = int(round(seconds / p.io_period))
    tail = int(round(10.0 / p.io_period))
    p.advance_io_period(n - tail)
    e0 = p.energies()['battery_j']
    out = p.advance_io_period(tail)
    e1 = p.energies()['battery_j']
    return p, out, (e1 - e0) / (tail * p.io_period), e1


@pytest.mark.parametrize('name', ['uuv_lwv_3kt_12h', 'uuv_mp_5kt', 'uuv_lwv_5kt'])
def test_switching_agrees_with_averaged(name):
    """Short switching runs against the averaged plant: steady battery power and run energy within
    1 %, speed on command (seed eq. 4.8 from the propeller power)."""
    rt = load_trial(name)
    ps, outs, pw_s, es = _steady(rt, 'switching', 40.0)
    pa, outa, pw_a, ea = _steady(rt, 'averaged', 40.0)
    assert pw_s == pytest.approx(pw_a, rel=0.01)
    assert es == pytest.approx(ea, rel=0.01)
    vcmd = outs['speed_cmd'][-1]
    for p, out in ((ps, outs), (pa, outa)):
        assert np.mean(out['speed']) == pytest.approx(vcmd, rel=0.005)
        wm = p.X[K.X_WM]
        tl, _s, _g = K._prop_torque(wm, 1.0, p.tw, p.tt, 0)
        v = (2 * 0.7 * wm * tl / (1000 * 0.3 * rt.vehicle.hull.frontal_area)) ** (1 / 3)
        assert out['speed'][-1] == pytest.approx(v, rel=1e-9)


def test_resume_bit_identical_and_batch_split(lwv):
    a = make_plant(lwv, 'switching')
    a.advance_io_period(300)
    snap = a.snapshot()
    ref = a.advance_io_period(400).data.copy()
    ref_state = (a.X.copy(), a.XI.copy())
    b = make_plant(lwv, 'switching')
    b.restore(snap)
    got = np.concatenate([b.advance_io_period(1).data.copy() for _ in range(400)])
    assert np.array_equal(ref, got)
    assert np.array_equal(ref_state[0], b.X) and np.array_equal(ref_state[1], b.XI)
    assert b.step_index == snap.step_index + 400 * b.n_sub
    assert got[-1, K.COL['t']] == b.step_index * 11e-6  # t = k * h, never accumulated
    with pytest.raises(ValueError):
        make_plant(lwv, 'averaged').restore(snap)


def test_external_pack_voltage(lwv):
    p = make_plant(lwv, 'averaged')
    p.advance_io_period(2000)
    soc0 = p.soc
    v_ext = 26.5
    out = p.advance_io_period(100, external_pack_voltage=v_ext)
    assert np.all(out['v_bat'] == v_ext)
    p_bus = out['p_bus'][-1]
    il2 = p_bus / (84.0 - 1.0)
    i_expect = 84.0 * il2 / (v_ext - 1.0) + 20.0 / v_ext
    assert out['i_bat'][-1] == pytest.approx(i_expect, rel=1e-12)
    # the internal pack (the twin) carries the demanded current
    q = float(np.sum(out['i_bat'])) * p.io_period
    assert soc0 - p.soc == pytest.approx(q / (111 * 7232.36), rel=1e-9)
    assert np.all(out['v_pack_model'] > v_ext)  # the twin pack sits near 28 V
    # a lower pack voltage needs more current for the same power
    out2 = p.advance_io_period(1, external_pack_voltage=np.array([22.0]))
    assert out2['i_bat'][0] > out['i_bat'][-1] * 1.15
    with pytest.raises(ValueError):
        p.advance_io_period(1, external_pack_voltage=float('nan'))


def test_blow_up_stops_with_last_good_state(lwv):
    p = make_plant(lwv, 'switching')
    p.advance_io_period(50)
    good = p.snapshot()
    p.P[K.P_EQ] = 1.2  # an unstable discrete current update
    with pytest.raises(SimulationError) as ei:
        p.advance_io_period(100)
    assert ei.value.status in (K.ST_NONFINITE, K.ST_RUNAWAY)
    assert 'last good state' in str(ei.value)
    # state is the start of the failing period, which is the last completed one
    assert p.step_index % p.n_sub == 0
    assert p.step_index >= good.step_index
    assert np.all(np.isfinite(p.X))
    # runaway pack current trip
    q = make_plant(lwv, 'averaged')
    q.P[K.P_IPACKMAX] = 1.0
    with pytest.raises(SimulationError, match='pack current'):
        q.advance_io_period(5000)
    assert q.step_index % q.n_sub == 0
    assert 0.0 < q.X[K.X_IBAT] <= 1.0  # the last good period was within the trip


def test_soc_stop(mp5):
    p = make_plant(mp5, 'averaged')
    p.P[K.P_SOCSTOP] = 0.849
    out = p.advance_io_period(200000)
    assert p.status == K.ST_SOC_STOP
    assert out['soc'][-1] <= 0.849 < out['soc'][-2]


def test_payload_schedule_power():
    rt = load_trial('uuv_lwv_survey_demo')
    p = make_plant(rt, 'averaged')

    def pw(t):
        return K.payload_power(t, p.pl_t0, p.pl_t1, p.pl_rep, p.pl_p)

    assert pw(10.0) == pytest.approx(10 + 10)  # passive sonar + comm/GPS fix
    assert pw(200.0) == pytest.approx(10)
    assert pw(1800.0 + 60.0) == pytest.approx(10 + 10)  # the repeated fix
    assert pw(40 * 60.0) == pytest.approx(10 + 50 + 25 + 10)
    assert pw(111 * 60.0) == pytest.approx(10 + 50 + 25 + 10 + 40)
    assert pw(4 * 3600.0 + 200.0) == 0.0  # passive sonar off, no fix due
    assert K.speed_command(32.5 * 60, p.sp_t, p.sp_v, False) == pytest.approx(4 * 1852 / 3600)


def test_mass_dynamics_option(tmp_path):
    import yaml

    from hail_msgs_py.configio import builtin_config_dir
    from hail_sim.config import trial_from_dict

    veh = yaml.safe_load((builtin_config_dir('vehicles') / 'uuv_mp.yaml').read_text())
    veh['hull']['mass_dynamics'] = True
    (tmp_path / 'veh.yaml').write_text(yaml.safe_dump(veh))
    tr = yaml.safe_load((builtin_config_dir('trials') / 'uuv_mp_3kt_12h.yaml').read_text())
    tr['vehicle'] = 'veh.yaml'
    rt = trial_from_dict(tr, base_dir=tmp_path)
    assert rt.vehicle.hull.mass_dynamics
    _, out, pw, _ = _steady(rt, 'averaged', 120.0)
    _, out0, pw0, _ = _steady(load_trial('uuv_mp_3kt_12h'), 'averaged', 120.0)
    assert np.mean(out['speed']) == pytest.approx(out['speed_cmd'][-1], rel=0.01)
    assert pw == pytest.approx(pw0, rel=0.01)
    # with mass the vehicle cannot jump to speed: it lags the algebraic model early on
    p = make_plant(rt, 'averaged')
    p0 = make_plant(load_trial('uuv_mp_3kt_12h'), 'averaged')
    o = p.advance_io_period(100)['speed'][-1]
    o0 = p0.advance_io_period(100)['speed'][-1]
    assert o < o0


def test_field_weakening_at_the_voltage_limit():
    """LWV at 5 kn: the back-EMF (P = 4, 334 rad/s) needs more than the 168 V bus gives, so Id* < 0
    brings |v_dq| onto the inverter's linear-range limit (V_bus - 2 V_f)/sqrt(3); the switching
    plant tracks the same Id* and both agree on the operating point."""
    rt = load_trial('uuv_lwv_5kt')
    vlim = (168.0 - 2.0) / math.sqrt(3.0)
    res = {}
    for fid in ('switching', 'averaged'):
        p = make_plant(rt, fid)
        _hold(p, 0.9, 334.0)
        p.advance_io_period(int(0.2 / p.io_period))
        out = p.advance_io_period(int(0.5 / p.io_period))
        res[fid] = (float(np.mean(out['iq'])), float(np.mean(out['id'])), float(np.mean(out['p_bus'])))
    iq, idd, _ = res['averaged']
    wr = 2 * 334.0
    vq = 2.98 * iq + wr * (0.156 + 11.4e-3 * idd)
    vd = 2.98 * idd - wr * 11.4e-3 * iq
    assert math.hypot(vq, vd) == pytest.approx(vlim, rel=1e-9)
    assert -3.0 < idd < -1.5
    assert math.hypot(2.98 * iq + wr * 0.156, wr * 11.4e-3 * iq) > vlim  # Id* = 0 would not fit
    assert res['switching'][0] == pytest.approx(iq, rel=0.04)
    assert res['switching'][1] == pytest.approx(idd, rel=0.05)


@pytest.mark.parametrize('name', ['uuv_mp_5kt', 'uuv_lwv_3kt_12h'])
def test_long_io_period_keeps_the_speed_loop_stable(name):
    """A 12 h lockstep trial runs at a 0.5 s I/O period; the speed loop and the hull still run
    every 10 ms inside it. Evaluated once a period, the PI against the algebraic hull made the
    MP at 5 kn alternate between 2.17 and 2.97 m/s and draw 4.4 % more energy."""
    import yaml

    from hail_msgs_py.configio import builtin_config_dir
    from hail_sim.config import trial_from_dict
    tr = yaml.safe_load((builtin_config_dir('trials') / f'{name}.yaml').read_text())
    tr['sim'].update(averaged_io_period='500 ms')
    long = make_plant(trial_from_dict(tr, base_dir=builtin_config_dir('trials')), 'averaged')
    short = make_plant(load_trial(name), 'averaged')
    assert long.io_period == pytest.approx(0.5) and short.io_period == pytest.approx(0.01)
    out = long.advance_io_period(1200)                   # 600 s
    short.advance_io_period(60000)
    speed = out['speed'][600:]
    assert speed.max() - speed.min() < 1e-3 * speed.mean()
    assert speed.mean() == pytest.approx(out['speed_cmd'][-1], rel=0.01)
    assert long.energies()['battery_j'] == pytest.approx(short.energies()['battery_j'], rel=1e-3)
