"""Cell and pack model: calibration points, exact ZOH, coulomb counting, thermal, resume."""

import math

import numpy as np
import pytest
from pydantic import ValidationError

from hail_sim import battery as b


@pytest.fixture(scope='module')
def cgr():
    return b.load_cell_parameters('cgr18650a')


def test_cgr18650a_voc_calibration_points(cgr):
    assert cgr.ocv(0.85) == pytest.approx(4.018198, abs=1e-6)
    assert cgr.ocv(0.6308) == pytest.approx(3.866, abs=1e-6)
    assert cgr.ocv(1.0) == pytest.approx(4.20, abs=1e-6)
    s = np.linspace(0.0, 1.0, 1001)
    v = [cgr.ocv(x) for x in s]
    assert np.all(np.diff(v) > 0.0)
    assert cgr.capacity_c == pytest.approx(7232.36)


def test_chen2006_published_voc():
    chen = b.load_cell_parameters('chen2006')
    assert chen.ocv(0.85) == pytest.approx(3.9797, abs=1e-4)
    s = 0.5
    expect = -1.031 * math.exp(-35 * s) + 3.685 + 0.2156 * s - 0.1178 * s**2 + 0.3201 * s**3
    assert chen.ocv(s) == pytest.approx(expect, rel=1e-12)


def test_pack_scaling_and_terminal_voltage(cgr):
    pk = b.PackModel(cgr, 7, 111)
    assert pk.open_circuit_voltage() == pytest.approx(7 * 4.018198, abs=1e-5)
    rs = 0.1562 * math.exp(-24.37 * 0.85) + 0.07446
    i = 11.1  # 0.1 A per cell
    assert pk.terminal_voltage(i) == pytest.approx(7 * (4.018198 - 0.1 * rs), abs=1e-6)
    assert pk.cell_voltage(i) == pytest.approx(4.018198 - 0.1 * rs, abs=1e-6)


def test_zoh_rc_step_response_exact(cgr):
    """Constant current from rest: V_TS(t) = R I (1 - exp(-t/tau)) whatever the step size (SOC frozen
    by a huge capacity so that R and C stay constant)."""
    data = cgr.model_dump()
    data['capacity_c'] = 1e15
    cell = b.CellParameters(**data)
    i = 1.0
    s = 0.85
    rts = 0.3208 * math.exp(-29.14 * s) + 0.04669
    cts = -752.9 * math.exp(-13.51 * s) + 703.6
    rtl = 6.603 * math.exp(-155.2 * s) + 0.04984
    ctl = -6056 * math.exp(-27.12 * s) + 4475
    for dt, n in ((0.001, 20000), (1.0, 20), (20.0, 1)):
        pk = b.PackModel(cell, 1, 1, soc=s)
        for _ in range(n):
            pk.advance(i, dt)
        t = dt * n
        x = pk.get_state()
        assert x[b.X_VTS] == pytest.approx(rts * i * (1 - math.exp(-t / (rts * cts))), rel=1e-9)
        assert x[b.X_VTL] == pytest.approx(rtl * i * (1 - math.exp(-t / (rtl * ctl))), rel=1e-9)
    # stable for a step far above tau: settles to R I
    pk = b.PackModel(cell, 1, 1, soc=s)
    pk.advance(i, 1e6)
    x = pk.get_state()
    assert x[b.X_VTS] == pytest.approx(rts * i, rel=1e-12)
    assert x[b.X_VTL] == pytest.approx(rtl * i, rel=1e-12)


def test_coulomb_counting(cgr):
    pk = b.PackModel(cgr, 7, 31, soc=0.85)
    i_pack = 6.2  # 0.2 A per cell
    for _ in range(3600):
        pk.advance(i_pack, 1.0)
    assert pk.soc == pytest.approx(0.85 - 0.2 * 3600 / 7232.36, abs=1e-12)
    assert pk.charge_out_c == pytest.approx(i_pack * 3600, rel=1e-12)


def test_capacity_hooks(cgr):
    data = cgr.model_dump()
    data.update(rate_coeff=0.1, temp_coeff_per_k=0.01, cycle_coeff=0.001, cycles=100)
    cell = b.CellParameters(**data)
    pk = b.PackModel(
        cell,
        1,
        1,
        soc=0.85,
        temperature_c=15.0,
        ambient_c=15.0,
        thermal={'heat_capacity_j_per_k': 1e12, 'thermal_resistance_k_per_w': 1.0},
    )
    i = 7232.36 / 3600.0  # 1C
    pk.advance(i, 10.0)
    f = (1 - 0.1) * (1 + 0.01 * (15.0 - 25.0)) * (1 - 0.1)
    assert pk.soc == pytest.approx(0.85 - 10.0 * i / (7232.36 * f), rel=1e-9)


def test_thermal_steady_state_and_time_constant(cgr):
    pk = b.PackModel(cgr, 1, 1, soc=0.85, temperature_c=25.0, ambient_c=25.0)
    data = cgr.model_dump()
    data['capacity_c'] = 1e15  # freeze SOC
    pk = b.PackModel(b.CellParameters(**data), 1, 1, soc=0.85, ambient_c=25.0)
    i = 4.0
    for _ in range(200):
        pk.advance(i, 100.0)
    x = pk.get_state()
    s = 0.85
    rs = 0.1562 * math.exp(-24.37 * s) + 0.07446
    rts = 0.3208 * math.exp(-29.14 * s) + 0.04669
    rtl = 6.603 * math.exp(-155.2 * s) + 0.04984
    p_loss = i * i * (rs + rts + rtl)
    assert x[b.X_TEMP] == pytest.approx(25.0 + p_loss * 15.0, rel=1e-6)
    # cooling from a hot start with no current: exact exponential
    pk.set_state(np.array([0.85, 0.0, 0.0, 45.0, 0.0]))
    pk.advance(0.0, 675.0)  # one time constant (45 J/K * 15 K/W)
    assert pk.temperature_c == pytest.approx(25.0 + 20.0 * math.exp(-1.0), rel=1e-12)


def test_resume_bit_identical(cgr):
    rng = np.random.default_rng(1)
    currents = rng.uniform(-2.0, 8.0, 400)
    a = b.PackModel(cgr, 5, 1, soc=0.8)
    for i in currents[:200]:
        a.advance(i, 0.25)
    snap = a.get_state()
    for i in currents[200:]:
        a.advance(i, 0.25)
    c = b.PackModel(cgr, 5, 1, soc=0.1)
    c.set_state(snap)
    for i in currents[200:]:
        c.advance(i, 0.25)
    assert np.array_equal(a.get_state(), c.get_state())
    snap[0] = 0.0
    assert a.soc != 0.0  # get_state returns a copy


def test_current_for_power(cgr):
    pk = b.PackModel(cgr, 7, 111)
    i = pk.current_for_power(100.0)
    assert i * pk.terminal_voltage(i) == pytest.approx(100.0, rel=1e-12)


def test_bad_cell_parameters_rejected(cgr, tmp_path):
    data = cgr.model_dump()
    data['functions'] = dict(data['functions'])
    data['functions']['r_s'] = [0.0, 0.0, -0.1, 0.0, 0.0, 0.0]
    with pytest.raises(ValidationError, match='r_s'):
        b.CellParameters(**data)
    data = cgr.model_dump()
    data['colour'] = 'red'
    with pytest.raises(ValidationError, match='colour'):
        b.CellParameters(**data)
    with pytest.raises(FileNotFoundError):
        b.load_cell_parameters('no_such_cell')
    p = tmp_path / 'cell.yaml'
    p.write_text('kind: cell\nname: x\ncapacity_c: -1\nfunctions: {}\n')
    with pytest.raises(ValidationError, match='capacity_c'):
        b.load_cell_parameters(p)


# Chen & Rincon-Mora 2006's R and C fits (design models.md section 1), [a, b, c, d, e, f] of
# a exp(b s) + c + d s + e s^2 + f s^3: both parameter sets use them verbatim
CHEN_RC = {
    'r_s': [0.1562, -24.37, 0.07446, 0, 0, 0],
    'r_ts': [0.3208, -29.14, 0.04669, 0, 0, 0],
    'c_ts': [-752.9, -13.51, 703.6, 0, 0, 0],
    'r_tl': [6.603, -155.2, 0.04984, 0, 0, 0],
    'c_tl': [-6056.0, -27.12, 4475.0, 0, 0, 0],
}
PINNED_VOC = {
    # docs/models.md section 1: Chen's form through 4.018198 V at 0.85, 3.866 V at 0.6308, 4.20 V at 1
    'cgr18650a': [-1.031, -35.0, 3.75513421, 0.2156, -0.56280567, 0.79207146],
    # design models.md section 1: the published Voc (-0.1178, not the +0.1178 typo)
    'chen2006': [-1.031, -35.0, 3.685, 0.2156, -0.1178, 0.3201],
    # docs/models.md section 1: through 4.018198 V at 0.85, 4.20 V at 1 and the test pack's MP end
    # states 0.51869 -> 3.81159 V, 0.32830 -> 3.76009 V (tools/calibrate_cgr18650a.py)
    'cgr18650a_testpack': [-1.031, -35.0, 3.66908071, 0.41986612, -0.70098677, 0.81203993],
    'cgr18650a_seed_replica': [-1.031, -35.0, 3.66908071, 0.41986612, -0.70098677, 0.81203993],
}
# the self-discharge conductance [S]: 1 / 156.45 ohm for the seed replica (fitted on LWV 3 kn alone)
PINNED_GSD = {'cgr18650a': 0.0, 'chen2006': 0.0, 'cgr18650a_testpack': 0.0,
              'cgr18650a_seed_replica': 1 / 156.45}


@pytest.mark.parametrize('name, capacity_c', [
    ('cgr18650a', 7232.36), ('chen2006', 0.85 * 3600), ('cgr18650a_testpack', 7232.36),
    ('cgr18650a_seed_replica', 7232.36)])
def test_cell_coefficients_the_kernels_run_on_are_pinned(name, capacity_c):
    """Every coefficient of the parameter array the kernels evaluate, typed in from its source: R0
    (r_s) +10 % or any coefficient moved 5 % fails here (issue 17)."""
    p = b.load_cell_parameters(name).to_array()
    for k, fn in enumerate(b.FUNC_NAMES):
        want = PINNED_VOC[name] if fn == 'voc' else CHEN_RC[fn]
        assert list(p[6 * k : 6 * k + 6]) == pytest.approx(want, rel=1e-12, abs=0.0), fn
    # seed Q_bat_max (C per cell) / Chen's 850 mAh; the hooks off; the thermal constants of the
    # CGR18650A (docs/models.md section 1: 45 J/K, 15 K/W)
    assert p[b.P_Q] == pytest.approx(capacity_c, rel=1e-12)
    assert list(p[b.P_RATE : b.P_CYCLES + 1]) == [0.0, 0.0, 0.0, 0.0]
    if name.startswith('cgr18650a'):
        assert (p[b.P_CTH], p[b.P_RTH]) == (45.0, 15.0)
    assert p[b.P_GSD] == pytest.approx(PINNED_GSD[name], rel=1e-12, abs=0.0)


def test_testpack_voc_calibration_points():
    """cgr18650a_testpack through its four points (as the YAML comment rounds them, 5 digits),
    monotonic, and steeper than cgr18650a below SOC 0.6 (docs/models.md section 1)."""
    tp = b.load_cell_parameters('cgr18650a_testpack')
    for soc, v in ((0.85, 4.018198), (1.0, 4.20), (0.51869, 3.81159), (0.32830, 3.76009)):
        assert tp.ocv(soc) == pytest.approx(v, abs=1e-5), soc
    s = np.linspace(0.0, 1.0, 1001)
    assert np.all(np.diff([tp.ocv(x) for x in s]) > 0.0)
    # steeper than cgr18650a below 0.6 (the issue: its curve was too flat there)
    old = b.load_cell_parameters('cgr18650a')
    assert tp.ocv(0.6308) - tp.ocv(0.33) == pytest.approx(0.0984, abs=5e-4)
    assert old.ocv(0.6308) - old.ocv(0.33) == pytest.approx(0.0726, abs=5e-4)


def test_self_discharge_exact_and_internal():
    """The seed replica's resistor across the SOC capacitor: at rest SOC decays as
    exp(-t / (R_sd Q)) for any step, the terminals' charge stays 0; under current the drain adds to
    coulomb counting; without the resistor the cell is the plain one."""
    rep = b.load_cell_parameters('cgr18650a_seed_replica')
    tau = 156.45 * 7232.36
    for dt, n in ((1.0, 86400), (86400.0, 1)):
        pk = b.PackModel(rep, 5, 1, soc=0.7)
        for _ in range(n):
            pk.advance(0.0, dt)
        assert pk.soc == pytest.approx(0.7 * math.exp(-86400.0 / tau), rel=1e-9)
        assert pk.charge_out_c == 0.0
    assert 0.7 - pk.soc == pytest.approx(0.0515, abs=5e-4)  # 5.1 % of the full charge in a day
    assert 0.7 / 156.45 == pytest.approx(4.47e-3, rel=1e-3)  # the 4.5 mA
    pk = b.PackModel(rep, 7, 31, soc=0.85)
    plain = b.PackModel(b.load_cell_parameters('cgr18650a_testpack'), 7, 31, soc=0.85)
    for _ in range(3600):
        pk.advance(6.2, 1.0)
        plain.advance(6.2, 1.0)
    drain = plain.soc - pk.soc
    assert drain == pytest.approx(3600 * 0.8 / tau, rel=0.01)  # mean SOC ~0.8 over the hour
    assert pk.charge_out_c == plain.charge_out_c
    data = rep.model_dump()
    data['self_discharge_resistance_ohm'] = 0.0
    with pytest.raises(ValidationError, match='self_discharge_resistance_ohm'):
        b.CellParameters(**data)


def test_soc_at_ocv_inverts_the_open_circuit_voltage(cgr):
    """How a lab puts a model at a rested cell (a trial's initial_soc_from: test_pack_ocv)."""
    for soc in (0.03, 0.2, 0.5, 0.85, 0.999):
        assert cgr.soc_at_ocv(cgr.ocv(soc)) == pytest.approx(soc, abs=1e-8)
    assert cgr.soc_at_ocv(3.9019599) == pytest.approx(0.7, abs=1e-6)   # Voc(0.7), seed fig 3.9
    for v in (cgr.ocv(0.0) - 0.01, 4.25):
        with pytest.raises(ValueError, match="outside cell cgr18650a's open-circuit range 2.7241 V"):
            cgr.soc_at_ocv(v)


def test_a_trial_started_at_another_soc_is_checked_again():
    from hail_sim.config import ConfigError, load_trial, with_initial_soc
    rt = load_trial('uuv_lwv_3kt_hail_demo')
    at = with_initial_soc(rt, 0.6)
    assert at.vehicle.pack.initial_soc == 0.6 and rt.vehicle.pack.initial_soc == 0.85
    assert at.vehicle.pack.init_term_voltage == pytest.approx(rt.cell.ocv(0.6))
    with pytest.raises(ConfigError, match='pack.soc_threshold must be below pack.initial_soc'):
        with_initial_soc(rt, 0.1)
