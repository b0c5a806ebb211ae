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
