"""Bit-identical behaviour of the plant kernels: short pure runs of both vehicles at both fidelities
(internal and external pack voltage) and HAIL-style loops, against final-state figures recorded from
the kernels before the layout refactor (issue 12). Exact equality: any change to the arithmetic, its
order or the state layout shows here. Regenerate (only for an intended change of behaviour) with
``python test/test_kernel_regression.py`` and paste its output over REF."""

import dataclasses

import numpy as np
import pytest

from hail_msgs_py import records as r
from hail_msgs_py.manifest import manifest_from_json
from hail_sim.config import load_trial, trial_from_resolved
from hail_supervisor.resolve import resolve_run
from hail_sim.vehicles import make_plant
from hail_sim.sim_loop import SimLoop


PURE = {
    # name: (trial, fidelity, sim seconds, external pack voltage)
    'uuv_switching': ('uuv_lwv_3kt_demo', 'switching', 3.0, None),
    'uuv_averaged': ('uuv_lwv_3kt_demo', 'averaged', 30.0, None),
    'uuv_mp5_averaged': ('uuv_mp_5kt', 'averaged', 20.0, None),  # field weakening
    'uuv_averaged_ext': ('uuv_lwv_3kt_demo', 'averaged', 5.0, 26.5),
    'hev_switching': ('hev_udds', 'switching', 24.0, None),  # UDDS: idle to 20 s, then away
    'hev_averaged': ('hev_udds', 'averaged', 120.0, None),  # shifts, regeneration
    'hev_switching_ext': ('hev_udds', 'switching', 22.0, 352.0),
}
HAIL = {
    # name: (trial, fidelity, periods after the first)
    'uuv_hail_averaged': ('uuv_lwv_3kt_demo', 'averaged', 300),
    'uuv_hail_switching': ('uuv_lwv_3kt_demo', 'switching', 200),
    'hev_hail_averaged': ('hev_udds', 'averaged', 2500),
}


def pure_figures(name, via_manifest=False):
    trial, fid, secs, ext = PURE[name]
    rt = load_trial(trial)
    if via_manifest:  # as the sim node and the report build it: from a run manifest's resolved dump
        m = manifest_from_json(resolve_run(trial, fidelity=fid).model_dump_json())
        rt = trial_from_resolved(m.resolved.model_dump())
    p = make_plant(rt, fid)
    out = p.advance_io_period(int(round(secs / p.io_period)), external_pack_voltage=ext)
    K = p.kernel
    return {
        'k': p.step_index,
        'soc': p.soc,
        'v_bat': float(p.X[K.X_VBAT]),
        'i_bat': float(p.X[K.X_IBAT]),
        'speed': float(p.X[K.X_V]),
        'out_sum': float(np.sum(getattr(out, 'full', out.data))),
        'x_sum': float(np.sum(p.X)),
        'xi': tuple(int(v) for v in p.XI),
    }


def hail_figures(name):
    trial, fid, n = HAIL[name]
    loop = SimLoop(make_plant(load_trial(trial), fid), hail=True)
    d = loop.start()
    for _ in range(n):
        d = loop.on_feedback(r.PackFeedback(d.stamp_ns, 0.98 * d.twin_voltage_v, d.current_a, 25.0))
    sim, twin, drive = loop.telemetry()
    e = loop.energies()
    return {
        'demand': (d.stamp_ns, d.current_a, d.twin_voltage_v),
        'energies': (e['hail_j'], e['twin_j'], e['battery_j']),
        'telemetry': tuple(
            v for rec in (sim, twin, drive) for v in dataclasses.astuple(rec) if type(v) in (int, float)
        ),
        'last_row_sum': float(sum(loop.last_row().values())),
    }


REF = {'hev_averaged': {'k': 120000,
                  'soc': 0.8445241909054382,
                  'v_bat': 404.5366776985095,
                  'i_bat': -27.0441515430957,
                  'speed': 6.862585307779735,
                  'out_sum': 97359427.05333811,
                  'x_sum': 2130446.79163374,
                  'xi': (120000, 0, 0, 0, 120, 12000, 0, 1, 118840, 3)},
 'hev_switching': {'k': 2400000,
                   'soc': 0.849368612309457,
                   'v_bat': 389.3497091802272,
                   'i_bat': 24.177847105783616,
                   'speed': 5.1536395115438705,
                   'out_sum': 125377165.9755381,
                   'x_sum': 160221.17746313126,
                   'xi': (2400000, 0, 1, 1, 24, 24000, 0, 0, 0, 0)},
 'hev_switching_ext': {'k': 2200000,
                       'soc': 0.8496022963261075,
                       'v_bat': 352.0,
                       'i_bat': 17.440414823124915,
                       'speed': 2.638789226666264,
                       'out_sum': 81065431.45457023,
                       'x_sum': 73387.24819017928,
                       'xi': (2200000, 1, 0, 1, 22, 22000, 0, 0, 0, 0)},
 'uuv_averaged': {'k': 30000,
                  'soc': 0.8498831603608576,
                  'v_bat': 28.103363292632626,
                  'i_bat': 3.4654919434455635,
                  'speed': 1.5433333331447585,
                  'out_sum': 1082399.98961421,
                  'x_sum': 10449.333783092878,
                  'xi': (30000, 0, 0, 0, 2, 3000, 0)},
 'uuv_averaged_ext': {'k': 5000,
                      'soc': 0.8499881951892547,
                      'v_bat': 26.5,
                      'i_bat': 2.883848215185914,
                      'speed': 1.378285035202593,
                      'out_sum': 113440.63624109462,
                      'x_sum': 1066.8964112957929,
                      'xi': (5000, 0, 0, 0, 1, 500, 0)},
 'uuv_mp5_averaged': {'k': 20000,
                      'soc': 0.8495993498638195,
                      'v_bat': 28.014373515568927,
                      'i_bat': 4.983340898340396,
                      'speed': 2.5722222222221953,
                      'out_sum': 967912.549964723,
                      'x_sum': 10619.422250632053,
                      'xi': (20000, 0, 0, 0, 3, 2000, 0)},
 'uuv_switching': {'k': 272727,
                   'soc': 0.8499948986255617,
                   'v_bat': 28.118096575406945,
                   'i_bat': 1.8834678589770855,
                   'speed': 1.1845851196798447,
                   'out_sum': 562570.7022387746,
                   'x_sum': 520.8814908957337,
                   'xi': (272727, 0, 1, 0, 1, 2997, 0)},
 'hev_hail_averaged': {'demand': (25000000000, 35.06314562561935, 385.60186771157754),
                       'energies': (54468.94321150316, 55578.14201939783, 54468.94321150316),
                       'telemetry': (25010000000,
                                     377.8915968436763,
                                     35.06314562561935,
                                     0.849146107822499,
                                     141250.59792053598,
                                     166344.28,
                                     25.008418066381022,
                                     25010000000,
                                     385.60186771157754,
                                     35.06314562561935,
                                     0.849146107822499,
                                     141250.59792053598,
                                     166344.28,
                                     25.008418066381022,
                                     25010000000,
                                     1.8364264656059213,
                                     255.271338437446,
                                     48.455447889360286,
                                     16.35081583278469,
                                     6.448491998855343,
                                     13.971904483925263),
                       'last_row_sum': 27817.373039286158},
 'uuv_hail_averaged': {'demand': (3000000000, 2.0753945268964644, 28.11718409292517),
                       'energies': (116.23473002349562, 118.60232927148633, 116.23473002349562),
                       'telemetry': (3010000000,
                                     27.554863181969836,
                                     2.0753945268964644,
                                     0.8499947462052712,
                                     682368.9482958321,
                                     802791.96,
                                     25.000000848913306,
                                     3010000000,
                                     28.11718409292517,
                                     2.0753945268964644,
                                     0.8499947462052712,
                                     682368.9482958321,
                                     802791.96,
                                     25.000000848913306,
                                     3010000000,
                                     0.05915532385818434,
                                     69.5035046902024,
                                     0.4303109916727208,
                                     2.68304013774198,
                                     1.1902213776925725,
                                     17.48825942512802),
                       'last_row_sum': 253.22280274902025},
 'uuv_hail_switching': {'demand': (200200000, 0.8680514931979773, 28.12329125489885),
                        'energies': (4.615260899209476, 4.70898672731289, 4.615260899209475),
                        'telemetry': (201201000,
                                      27.56094054395839,
                                      0.8680514931979773,
                                      0.8499997914281443,
                                      682372.9985601911,
                                      802791.96,
                                      25.000000018754477,
                                      201201000,
                                      28.12329125489885,
                                      0.8680514931979773,
                                      0.8499997914281443,
                                      682372.9985601911,
                                      802791.96,
                                      25.000000018754477,
                                      201201000,
                                      2.990862074104396,
                                      19.09124796722675,
                                      0.14270102003445317,
                                      0.08849594735082382,
                                      0.5232720323105837,
                                      3.3802291364118475),
                        'last_row_sum': 132.12789046857003}}


@pytest.mark.parametrize('name', sorted(PURE))
def test_pure_run_is_bit_identical(name):
    assert pure_figures(name) == REF[name]


@pytest.mark.parametrize('name', ['uuv_switching', 'uuv_averaged', 'hev_switching', 'hev_averaged'])
def test_a_plant_from_the_run_manifest_is_bit_identical(name):
    """The sim node and the report build the plant from the manifest (JSON, SI numbers), not the
    trial's YAML: the same figures, exactly."""
    assert pure_figures(name, via_manifest=True) == REF[name]


@pytest.mark.parametrize('name', sorted(HAIL))
def test_hail_loop_is_bit_identical(name):
    assert hail_figures(name) == REF[name]


if __name__ == '__main__':
    import pprint

    ref = {n: pure_figures(n) for n in sorted(PURE)} | {n: hail_figures(n) for n in sorted(HAIL)}
    print('REF = ' + pprint.pformat(ref, width=104, sort_dicts=False))
