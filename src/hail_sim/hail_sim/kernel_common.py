"""What the UUV and HEV kernels share: status codes, fidelity modes, the head of the int state
``XI`` and the common output columns (both as :class:`~hail_sim.layout.Layout`), and the
``inline='always'`` helpers both kernels compile into their period loop: the hysteresis inverter
step, the end-of-period checks and the rollback to the period's start. (The pack's period update
stays in each kernel as three calls of the :mod:`hail_sim.battery` cell functions: an inlined
helper taking the cell arrays adds reference counting to the period loop, 5 % of the averaged UUV
kernel.)

Caching: numba's cache of a kernel watches the kernel's own file only; the helpers here (and the
cell functions of :mod:`hail_sim.battery`) are compiled into the kernels, so after editing this file
touch ``uuv_kernel.py`` and ``hev_kernel.py`` (or remove their ``__pycache__/*.nb*``).
"""

# The index constants (XI_*, O_*) are made from the layouts below (layout.export): ruff cannot
# see them (F821); numba resolves them as module-level ints, and an unknown one fails at compile.
# ruff: noqa: F821

from __future__ import annotations

import math

from numba import njit

from .layout import Layout, export

ST_OK = 0
ST_SOC_STOP = 1
ST_NONFINITE = 2
ST_RUNAWAY = 3
ST_PACK_TRIP = 4
ST_COLLAPSE = 5
STATUS_TEXT = {
    ST_OK: 'ok',
    ST_SOC_STOP: 'SOC reached the mission stop value',
    ST_NONFINITE: 'numerical blow-up: a state became NaN or infinite',
    ST_RUNAWAY: 'runaway motor current (beyond twice the switch current limit)',
    ST_PACK_TRIP: 'runaway pack current (beyond pack.max_pack_current)',
    ST_COLLAPSE: 'the pack cannot deliver the demanded power (terminal voltage collapse)',
}

MODE_SWITCHING = 0
MODE_AVERAGED = 1

# int state XI: the slots every kernel has, in this order (a kernel extends it with its own)
XI_COMMON = Layout(
    'XI_',
    'K',  # step index, t = k h
    'SA',  # the three inverter switch states
    'SB',
    'SC',
    'SEG',  # cached table / schedule segment
    'PERIOD',  # I/O periods completed
    'STATUS',  # ST_* of the last call
)
export(globals(), XI_COMMON)

# output columns every plant writes first, in this order (the HEV plant adds its own after them)
OUT_COMMON = Layout(
    'O_',
    't',
    'speed',
    'speed_cmd',
    'omega_m',
    'torque',
    'iq',
    'id',
    'p_bus',
    'p_bat',
    'i_bat',
    'v_bat',
    'soc',
    'temp_c',
    'p_payload',
    'v_pack_model',
    'torque_cmd',
)


@njit(cache=True, nogil=True, inline='always')
def hysteresis_inverter(ia, ib, ic, ra, rb, rc, band, sa, sb, sc, rig, vf, vdc):
    """One step of the two-level inverter under hysteresis current control (both vehicles):
    a leg switches when its phase current leaves its reference +/- band, and drops
    rig * i + vf * sign(i) (IGBT or diode). Returns the switch states, leg voltages and drops."""
    if ia > ra + band:
        sa = 0
    elif ia < ra - band:
        sa = 1
    if ib > rb + band:
        sb = 0
    elif ib < rb - band:
        sb = 1
    if ic > rc + band:
        sc = 0
    elif ic < rc - band:
        sc = 1
    da = rig * ia + (vf if ia > 0.0 else (-vf if ia < 0.0 else 0.0))
    db = rig * ib + (vf if ib > 0.0 else (-vf if ib < 0.0 else 0.0))
    dc = rig * ic + (vf if ic > 0.0 else (-vf if ic < 0.0 else 0.0))
    return sa, sb, sc, vdc * sa - da, vdc * sb - db, vdc * sc - dc, da, db, dc


@njit(cache=True, nogil=True, inline='always')
def period_status(s0, s1, s2, v, ib, soc, i2, imax, ipackmax):
    """The end-of-period checks: the machine states ``s0..s2``, the vehicle speed, the pack current
    and the SOC finite; the squared machine current ``i2`` within twice the switch current limit;
    the pack current within its limit."""
    if not (
        math.isfinite(s0)
        and math.isfinite(s1)
        and math.isfinite(s2)
        and math.isfinite(v)
        and math.isfinite(ib)
        and math.isfinite(soc)
    ):
        return ST_NONFINITE
    if i2 > 4.0 * imax * imax:
        return ST_RUNAWAY
    if abs(ib) > ipackmax:
        return ST_PACK_TRIP
    return ST_OK


@njit(cache=True, nogil=True, inline='always')
def rollback(X, XI, bx, bxi, status):
    """Back to the state saved at the start of the failing period (``bx``/``bxi``), and say why."""
    X[:] = bx
    XI[:] = bxi
    XI[XI_STATUS] = status
