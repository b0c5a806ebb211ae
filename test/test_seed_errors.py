"""The emulator's `seed` preset against the seed's own results (tables 4.4-4.7).

Each of the four UUV missions' test-pack current (the pure Sim's, one string) goes through the
emulated bench's load path (the appendix A analog programming, the D/A's 2.93 mA steps, the 3 A
supply in parallel, the drawn gain and offset), and the energy the pack then delivers is compared
with the Sim's, as the seed compared its logger with its Sim. The seed's 20 trials: 0.08-3.15 %,
19 of them below Sim. Whole HAIL trials through DDS show the same (bench/README.md, seed-errors);
this test keeps the preset's calibration honest in seconds.
"""

import numpy as np
import pytest

from hail_hw_bridge.emulator.bench import AO_PROG, Bench, BenchConfig
from hail_sim import sim
from hail_sim.config import load_trial

MISSIONS = ('uuv_lwv_3kt_12h', 'uuv_lwv_5kt', 'uuv_mp_3kt_12h', 'uuv_mp_5kt')
SEEDS = range(1, 21)


@pytest.fixture(scope='module')
def string_currents():
    out = {}
    for name in MISSIONS:
        rt = load_trial(name)
        res = sim.run(rt, 'averaged', progress=False, chunk_s=600.0, decimation_s=10.0)
        m = rt.vehicle.pack.m_parallel
        out[name] = (res.series['i_bat'][1:] / m, res.series['v_bat'][1:])
    return out


def delivered(bench: Bench, i_string: np.ndarray) -> np.ndarray:
    """The test pack's current for each commanded one, through the load's analog input."""
    ld, sup = bench.load, bench.supply
    ld.input_on, ld.ext_enabled, ld.range_a = True, True, 6.0
    sup.voltage_v, sup.current_a, sup.output_on = 21.0, 3.0, True
    out = np.empty_like(i_string)
    for k, i in enumerate(i_string):
        # the bridge: load = test current + the supply's 3 A, 10 V = 6 A, appendix A's 1/1.012 trim
        bench.ao[AO_PROG] = (i + 3.0) * 10.0 / 6.0 / 1.012
        bench.changed()
        out[k] = bench.i_load - bench.i_supply
    return out


def test_seed_preset_errors_fall_in_the_seeds_range(string_currents):
    """20 draws per mission: every error inside the seed's 3.2 %, a mean error of the seed's
    size (its tables: 0.74-1.82 %), and most below Sim (the seed: 19 of 20; here 86 %). The 3 kn
    LWV pack's 31-32 mA never crosses a 2.93 mA step in 12 h, so there the step's rounding and
    the offset spread the errors to both sides (-2.0 to +1.7 %)."""
    pooled = []
    for name, (i, v) in string_currents.items():
        errs = []
        for seed in SEEDS:
            b = Bench(BenchConfig(lockstep=True, imperfections='seed', seed=seed))
            errs.append(100.0 * (np.sum(v * delivered(b, i)) / np.sum(v * i) - 1.0))
        errs = np.array(errs)
        assert np.all(np.abs(errs) < 3.2), (name, errs.round(2))
        assert 0.5 < np.mean(np.abs(errs)) < 1.9, (name, errs.round(2))
        pooled += list(errs)
    assert np.mean(np.array(pooled) < 0) >= 0.75


def test_ideal_preset_delivers_the_command(string_currents):
    i, v = string_currents['uuv_lwv_3kt_12h']
    got = delivered(Bench(BenchConfig(lockstep=True, imperfections='ideal', seed=1)), i)
    assert np.sum(v * got) / np.sum(v * i) - 1.0 == pytest.approx(0.0, abs=1e-9)
