"""Full-length seed missions with the averaged plant against seed tables 4.2-4.7 and appendix B.

Seed targets (docs/models.md section 4): average power (tables 4.2, 4.3; the 5-knot averages are
energy / run length), simulated energy (tables 4.4-4.7), end SOC and predicted endurance (table 4.3),
and the test pack's end open-circuit voltage (appendix B, 5 cells, validation data only).

End SOC: the seed's 0.6308 (LWV) and 0.4921 (MP) are not consistent with its own energy and pack
voltage under coulomb counting with Q = 7232.36 C per cell (docs/models.md, "Validation"): the model
here is held to a documented 0.035 / 0.02 of them, and to exact consistency of its own SOC, charge,
energy and predicted endurance.
"""

import pytest

from hail_sim import sim
from hail_sim.config import load_trial

# trial: (average power W, sim energy Wh, end SOC or None, end OCV per cell V (appendix B mean),
#         SOC tolerance)
SEED = {
    'uuv_lwv_3kt_12h': (97.99, 1167.7, 0.6308, (19.32 + 19.34 + 19.32 + 19.32 + 19.34) / 25, 0.035),
    'uuv_mp_3kt_12h': (47.42, 565.04, 0.4921, (19.01 + 19.04 * 4) / 25, 0.02),
    'uuv_lwv_5kt': (379.0, 2401.9, None, (18.94 + 18.96 + 18.93 + 18.94 + 18.925) / 25, None),
    'uuv_mp_5kt': (144.6, 879.25, None, (18.71 * 3 + 18.73 * 2) / 25, None),
}
SEED_RUN_LENGTH = {
    'uuv_lwv_3kt_12h': 43200,
    'uuv_mp_3kt_12h': 43200,
    'uuv_lwv_5kt': 22818,
    'uuv_mp_5kt': 21908,
}


@pytest.fixture(scope='module')
def results():
    return {}


@pytest.mark.slow
@pytest.mark.parametrize('name', list(SEED))
def test_seed_mission_averaged(name, results):
    rt = load_trial(name)
    res = sim.run(rt, 'averaged', progress=False, chunk_s=600.0, decimation_s=60.0)
    s = res.summary
    p_seed, e_seed, soc_seed, ocv_seed, soc_tol = SEED[name]
    assert s['stop_reason'] == 'duration'
    assert s['run_length_s'] == pytest.approx(SEED_RUN_LENGTH[name], abs=0.02)
    # average power and simulated energy within 5 % of the seed
    assert s['average_power_w'] == pytest.approx(p_seed, rel=0.05)
    assert s['energy_wh'] == pytest.approx(e_seed, rel=0.05)
    # own consistency: coulomb counting and the seed's endurance extrapolation
    n_cells_par = rt.vehicle.pack.m_parallel
    assert s['start_soc'] - s['end_soc'] == pytest.approx(
        s['charge_ah'] * 3600 / (7232.36 * n_cells_par), rel=1e-9
    )
    expect_end = s['run_length_s'] * 0.65 / (0.85 - s['end_soc'])
    assert s['predicted_endurance_s'] == pytest.approx(expect_end, rel=1e-12)
    if soc_seed is not None:
        assert s['end_soc'] == pytest.approx(soc_seed, abs=soc_tol)
        # the endurance extrapolation reproduces the seed's 35:35:02 / 21:47:38 from the seed's SOC
        seed_end = sim.predicted_endurance(43200.0, 0.85, soc_seed)
        assert sim.hms(seed_end) == {'uuv_lwv_3kt_12h': '35:35:02', 'uuv_mp_3kt_12h': '21:47:38'}[name]
    # end open-circuit voltage per cell against the real test pack (validation data)
    ocv_cell = s['end_open_circuit_voltage_v'] / rt.vehicle.pack.n_series
    assert ocv_cell == pytest.approx(ocv_seed, abs=0.06)
    # the speed held the command over the mission (decimated series)
    assert abs(s['mean_speed_mps'] - rt.mission.speed_profile.speed[0]) < 0.01
    assert s['wall_time_s'] < 60.0  # 10x regression bound (about 3 s here)
    results[name] = s


def test_pack_thermal_stays_near_ambient():
    """At these C-rates (0.03-0.1 C per cell) the lumped cell model heats by well under 1 K."""
    rt = load_trial('uuv_mp_5kt')
    res = sim.run(rt, 'averaged', duration_s=3600.0, progress=False)
    assert 25.0 < res.summary['end_cell_temperature_c'] < 25.5
