"""Compiled UUV plant kernel (numba, ``nogil``): PMSM drive, boost, propeller, hull, hotel loads,
pack. docs/models.md section 2; the cell equations come from :mod:`hail_sim.battery`.

All state lives in two arrays: ``X`` (float64, :data:`X_SIZE`) and ``XI`` (int64, :data:`XI_SIZE`:
the step index ``k``, the three inverter switch states, the propeller-table segment, the period
counter and the status). Time is ``t = k * h``. One call of :func:`advance_periods` advances a batch
of I/O periods of ``n_sub`` plant steps each and writes one output row per period.

Per I/O period (both fidelities): the speed PI loop (vehicle speed error -> torque command, torque
and current limits), the hotel/payload power, ``n_sub`` plant steps of the drive, then the vehicle
speed (eq. 4.8, or hull mass dynamics), the two boost stages (1 V device drop on each inductor
current, regulated 84 V and 168 V) and the pack: its current for the period is solved from the
period's mean bus power against either the internal pack model or an external pack voltage, and
the pack advances over the period with the exact ZOH update at that constant current.

Per plant step:
- ``switching`` (mode 0): abc hysteresis current control around iq* (id* = 0), inverter pole
  voltages from the bus with IGBT/diode conduction drops (V_f + R i), rotor-frame PMSM with the
  exact ZOH update of each RL axis (speed frozen over the step), rotor angle, explicit mechanics.
- ``averaged`` (mode 1): ideal current-regulated inverter (iq = iq*, id = 0), steady-state dq
  voltages, mean conduction loss of a sinusoidal current, semi-implicit mechanics (any step).

Caching: numba's on-disk cache (``cache=True``) is invalidated by changes to *this* file only. The
cell functions from :mod:`hail_sim.battery` are compiled into these kernels, so after editing them
touch this file (or remove ``__pycache__/uuv_kernel*.nb*``) to force a recompile.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .battery import X_QOUT, X_SIZE as CELL_X_SIZE, X_SOC, X_TEMP, cell_advance, cell_ocv, cell_thevenin

# ---- parameter array P ------------------------------------------------------------------------
P_H = 0
P_TIO = 1
P_RS = 2
P_LD = 3
P_LQ = 4
P_FLUX = 5
P_PP = 6  # pole pairs P/2
P_J = 7
P_BM = 8
P_VDC = 9
P_VMID = 10
P_VBD = 11  # boost device drop
P_RIGBT = 12
P_VIGBT = 13
P_TMAX = 14
P_IMAX = 15
P_BAND = 16
P_KP = 17
P_KI = 18
P_ETA = 19
P_GEAR = 20
P_HRCDA = 21  # 0.5 rho Cd A
P_MASS = 22
P_MASSDYN = 23
P_VA = 24
P_PCTRL = 25
P_NSER = 26
P_MPAR = 27
P_AMB = 28
P_IPACKMAX = 29
P_VMINCELL = 30
P_SOCSTOP = 31
P_EQ = 32
P_GQ = 33
P_ED = 34
P_GD = 35
P_KT = 36
P_KR = 37
P_STEPINTERP = 38
P_FW = 39  # field weakening on/off
P_VLIM = 40  # phase voltage amplitude limit for field weakening
P_SIZE = 41

# ---- float state X ----------------------------------------------------------------------------
X_IQ = 0
X_ID = 1
X_WM = 2
X_TH = 3
X_C = 4
X_S = 5
X_V = 6
X_INT = 7
X_IQREF = 8
X_TEREF = 9
X_IBAT = 10
X_VBAT = 11
X_E_BAT = 12
X_E_BUS = 13
X_Q_BAT = 14
X_E_AUX = 15
X_E_BOOST = 16
X_E_CU = 17
X_E_INV = 18
X_E_SHAFT = 19
X_E_PROP = 20
X_E_WATER = 21
X_E_BATLOSS = 22
X_PBUS = 23
X_IDREF = 24
X_CELL = 25
X_SIZE = X_CELL + CELL_X_SIZE

# ---- int state XI -----------------------------------------------------------------------------
XI_K = 0
XI_SA = 1
XI_SB = 2
XI_SC = 3
XI_SEG = 4
XI_PERIOD = 5
XI_STATUS = 6
XI_SIZE = 7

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

# ---- output columns ---------------------------------------------------------------------------
OUT_COLUMNS = (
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
N_OUT = len(OUT_COLUMNS)
COL = {name: i for i, name in enumerate(OUT_COLUMNS)}

MODE_SWITCHING = 0
MODE_AVERAGED = 1
SQ3_2 = math.sqrt(3.0) / 2.0
TWO_PI = 2.0 * math.pi


@njit(cache=True, nogil=True, inline='always')
def _prop_torque(wm, gear, tw, tt, seg):
    """Load torque at the motor shaft, its slope d/dwm, and the table segment (cached search)."""
    x = abs(wm) * gear
    n = tw.shape[0]
    while seg < n - 2 and x > tw[seg + 1]:
        seg += 1
    while seg > 0 and x < tw[seg]:
        seg -= 1
    slope = (tt[seg + 1] - tt[seg]) / (tw[seg + 1] - tw[seg])
    t = tt[seg] + slope * (x - tw[seg])
    if wm < 0.0:
        t = -t
    return gear * t, gear * gear * slope, seg


@njit(cache=True, nogil=True)
def speed_command(t, sp_t, sp_v, step_interp):
    n = sp_t.shape[0]
    if t <= sp_t[0]:
        return sp_v[0]
    for i in range(n - 1):
        if t < sp_t[i + 1]:
            if step_interp:
                return sp_v[i]
            f = (t - sp_t[i]) / (sp_t[i + 1] - sp_t[i])
            return sp_v[i] + f * (sp_v[i + 1] - sp_v[i])
    return sp_v[n - 1]


@njit(cache=True, nogil=True)
def payload_power(t, pl_t0, pl_t1, pl_rep, pl_p):
    p = 0.0
    for i in range(pl_t0.shape[0]):
        t0 = pl_t0[i]
        if t < t0:
            continue
        dur = pl_t1[i] - t0
        if pl_rep[i] > 0.0:
            if (t - t0) % pl_rep[i] < dur:
                p += pl_p[i]
        elif t < pl_t1[i]:
            p += pl_p[i]
    return p


# the speed loop's and the hull's period (the I/O period where that is shorter)
CONTROL_PERIOD_S = 0.01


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


@njit(cache=True, nogil=True)
def _steps_switching(P, X, XI, tw, tt, iqref, idref, n_sub):
    h = P[P_H]
    vdc = P[P_VDC]
    band = P[P_BAND]
    vf = P[P_VIGBT]
    rig = P[P_RIGBT]
    ld = P[P_LD]
    lq = P[P_LQ]
    flux = P[P_FLUX]
    pp = P[P_PP]
    eq = P[P_EQ]
    gq = P[P_GQ]
    ed = P[P_ED]
    gd = P[P_GD]
    kt = P[P_KT]
    kr = P[P_KR]
    gear = P[P_GEAR]
    bm = P[P_BM]
    h_j = h / P[P_J]
    iq = X[X_IQ]
    idd = X[X_ID]
    wm = X[X_WM]
    th = X[X_TH]
    c = math.cos(th)
    s = math.sin(th)
    sa = XI[XI_SA]
    sb = XI[XI_SB]
    sc = XI[XI_SC]
    seg = XI[XI_SEG]
    ebus = 0.0
    einv = 0.0
    ecu = 0.0
    esh = 0.0
    eprop = 0.0
    te = 0.0
    for _ in range(n_sub):
        cb = -0.5 * c + SQ3_2 * s
        sbb = -0.5 * s - SQ3_2 * c
        ia = iq * c + idd * s
        ib = iq * cb + idd * sbb
        ic = -ia - ib
        ra = iqref * c + idref * s
        rb = iqref * cb + idref * sbb
        rc = -ra - rb
        sa, sb, sc, va, vb, vc, da, db, dc = hysteresis_inverter(ia, ib, ic, ra, rb, rc, band, sa, sb, sc,
                                                                 rig, vf, vdc)
        vac = va - vc
        vbc = vb - vc
        vq = (2.0 / 3.0) * (vac * c + vbc * cb)
        vd = (2.0 / 3.0) * (vac * s + vbc * sbb)
        wr = pp * wm
        te = kt * iq + kr * idd * iq
        tl, _slope, seg = _prop_torque(wm, gear, tw, tt, seg)
        esh += te * wm
        eprop += tl * wm
        uq = vq - wr * (flux + ld * idd)
        ud = vd + wr * lq * iq
        iq1 = iq * eq + uq * gq
        id1 = idd * ed + ud * gd
        # energy over the step: the voltages are held, the currents move by up to a band per step:
        # use the mean current of the step (the start value alone biases the bus power by |v| di/2)
        iqm = 0.5 * (iq + iq1)
        idm = 0.5 * (idd + id1)
        iam = iqm * c + idm * s
        ibm = iqm * cb + idm * sbb
        icm = -iam - ibm
        ebus += vdc * (sa * iam + sb * ibm + sc * icm)
        einv += da * iam + db * ibm + dc * icm
        ecu += iqm * iqm + idm * idm
        iq = iq1
        idd = id1
        wm += h_j * (te - tl - bm * wm)
        dth = wr * h
        d2 = dth * dth
        cd = 1.0 - d2 * (0.5 - d2 * (1.0 / 24.0))
        sd = dth * (1.0 - d2 * (1.0 / 6.0 - d2 * (1.0 / 120.0)))
        c, s = c * cd - s * sd, s * cd + c * sd
        th += dth
    th = th % TWO_PI
    X[X_IQ] = iq
    X[X_ID] = idd
    X[X_WM] = wm
    X[X_TH] = th
    X[X_C] = c
    X[X_S] = s
    XI[XI_SA] = sa
    XI[XI_SB] = sb
    XI[XI_SC] = sc
    XI[XI_SEG] = seg
    X[X_E_CU] += 1.5 * P[P_RS] * ecu * h
    X[X_E_INV] += einv * h
    X[X_E_SHAFT] += esh * h
    X[X_E_PROP] += eprop * h
    return ebus * h, te


@njit(cache=True, nogil=True)
def _steps_averaged(P, X, XI, tw, tt, iqref, idref, n_sub):
    h = P[P_H]
    rs = P[P_RS]
    lq = P[P_LQ]
    flux = P[P_FLUX]
    pp = P[P_PP]
    kt = P[P_KT]
    gear = P[P_GEAR]
    bm = P[P_BM]
    jj = P[P_J]
    vf = P[P_VIGBT]
    rig = P[P_RIGBT]
    iq = iqref
    idd = idref
    i2 = iq * iq + idd * idd
    amp = math.sqrt(i2)
    pinv = 3.0 * (vf * (2.0 / math.pi) * amp + 0.5 * rig * i2)
    te = kt * iq + P[P_KR] * idd * iq
    wm = X[X_WM]
    ld = P[P_LD]
    th = X[X_TH]
    seg = XI[XI_SEG]
    ebus = 0.0
    esh = 0.0
    eprop = 0.0
    for _ in range(n_sub):
        tl, slope, seg = _prop_torque(wm, gear, tw, tt, seg)
        wr = pp * wm
        vq = rs * iq + wr * (flux + ld * idd)
        vd = rs * idd - wr * lq * iq
        ebus += 1.5 * (vq * iq + vd * idd) + pinv
        esh += te * wm
        eprop += tl * wm
        wm += h * (te - tl - bm * wm) / (jj + h * (slope + bm))
        th += wr * h
    th = th % TWO_PI
    X[X_IQ] = iq
    X[X_ID] = idd
    X[X_WM] = wm
    X[X_TH] = th
    X[X_C] = math.cos(th)
    X[X_S] = math.sin(th)
    XI[XI_SEG] = seg
    X[X_E_CU] += 1.5 * rs * i2 * h * n_sub
    X[X_E_INV] += pinv * h * n_sub
    X[X_E_SHAFT] += esh * h
    X[X_E_PROP] += eprop * h
    return ebus * h, te


@njit(cache=True, nogil=True)
def field_weakening_id(P, wr, iq):
    """Id* = 0 while the steady-state voltage fits in P_VLIM; above it the (least negative) Id*
    that brings |v_dq| to the limit, or the Id* of minimum voltage when none does (>= -P_IMAX)."""
    rs = P[P_RS]
    b = rs * iq + wr * P[P_FLUX]
    d = -wr * P[P_LQ] * iq
    vl = P[P_VLIM]
    if b * b + d * d <= vl * vl:
        return 0.0
    a = wr * P[P_LD]
    qa = a * a + rs * rs
    qb = a * b + rs * d
    disc = qb * qb - qa * (b * b + d * d - vl * vl)
    if disc >= 0.0:
        idr = (-qb + math.sqrt(disc)) / qa
    else:
        idr = -qb / qa
    return max(min(idr, 0.0), -P[P_IMAX])


@njit(cache=True, nogil=True)
def _solve_pack_current(CP, xc, nser, mpar, p_mid, p_aux, vbd, i0):
    """Pack current I with V = n (E - R I/m):  I = p_mid / (V - vbd) + p_aux / V  (Newton, 6 its)."""
    e, r = cell_thevenin(CP, xc)
    ve = nser * e
    rp = nser * r / mpar
    i = i0
    for _ in range(6):
        v = ve - rp * i
        vl = v - vbd if p_mid >= 0.0 else v + vbd
        if vl <= 0.0 or v <= 0.0:
            return i, -1.0
        g = i - p_mid / vl - p_aux / v
        dg = 1.0 + p_mid * (-rp) / (vl * vl) * 1.0 + p_aux * (-rp) / (v * v)
        i = i - g / dg
    return i, ve - rp * i


@njit(cache=True, nogil=True)
def advance_periods(
    mode, P, CP, X, XI, tw, tt, sp_t, sp_v, pl_t0, pl_t1, pl_rep, pl_p, n_sub, n_periods, ext_v, out, bx, bxi
):
    """Advance ``n_periods`` I/O periods of ``n_sub`` steps. ``ext_v[j]`` is the external pack
    voltage for period j (NaN: use the internal pack). Writes ``out[j, :]``. Returns the number of
    periods completed; on a numerical failure the state is restored to the start of the failing
    period (``bx``/``bxi`` are scratch copies) and ``XI[XI_STATUS]`` says why."""
    h = P[P_H]
    tio = P[P_TIO]
    nser = P[P_NSER]
    mpar = P[P_MPAR]
    vmid = P[P_VMID]
    vbd = P[P_VBD]
    xc = X[X_CELL : X_CELL + CELL_X_SIZE]
    for j in range(n_periods):
        bx[:] = X
        bxi[:] = XI
        t0 = XI[XI_K] * h
        ppay = payload_power(t0, pl_t0, pl_t1, pl_rep, pl_p)
        # the speed loop and the hull run every CONTROL_PERIOD_S (or every period if shorter): at
        # a long I/O period (a 12 h lockstep trial's 0.5 s) a PI evaluated once a period against
        # the algebraic hull turned into a period-2 limit cycle (MP 5 kn: 2.17 / 2.97 m/s)
        n_ctl = min(n_sub, max(1, int(round(tio / CONTROL_PERIOD_S))))
        base = n_sub // n_ctl
        ebus = 0.0
        e_water = 0.0
        tmax = P[P_TMAX]
        imax = P[P_IMAX]
        for c in range(n_ctl):
            ns = base + (1 if c < n_sub - base * n_ctl else 0)
            dt = ns * h
            vcmd = speed_command(XI[XI_K] * h, sp_t, sp_v, P[P_STEPINTERP] > 0.0)
            # speed PI, integrator clamped (anti-windup), torque and current limits
            err = vcmd - X[X_V]
            integ = X[X_INT] + P[P_KI] * err * dt
            integ = min(max(integ, -tmax), tmax)
            teref = min(max(P[P_KP] * err + integ, -tmax), tmax)
            iqref = teref / P[P_KT]
            iqref = min(max(iqref, -imax), imax)
            idref = 0.0
            if P[P_FW] > 0.0:
                idref = field_weakening_id(P, P[P_PP] * X[X_WM], iqref)
                if iqref * iqref + idref * idref > imax * imax:
                    iqref = math.copysign(math.sqrt(imax * imax - idref * idref), iqref)
            X[X_IDREF] = idref
            X[X_INT] = integ
            X[X_TEREF] = teref
            X[X_IQREF] = iqref
            if mode == MODE_SWITCHING:
                eb, te = _steps_switching(P, X, XI, tw, tt, iqref, idref, ns)
            else:
                eb, te = _steps_averaged(P, X, XI, tw, tt, iqref, idref, ns)
            ebus += eb
            XI[XI_K] += ns
            # hull: eq. 4.8 (algebraic) or mass dynamics, from the propeller's power into the water
            wm = X[X_WM]
            tl, _sl, _sg = _prop_torque(wm, P[P_GEAR], tw, tt, XI[XI_SEG])
            p_water = P[P_ETA] * tl * wm
            v = X[X_V]
            if P[P_MASSDYN] > 0.0:
                thrust = p_water / max(abs(v), 0.05)
                vr = v - P[P_VA]
                v = (P[P_MASS] * v + dt * thrust) / (P[P_MASS] + dt * P[P_HRCDA] * abs(vr))
            else:
                v = P[P_VA] + (max(p_water, 0.0) / P[P_HRCDA]) ** (1.0 / 3.0)
            X[X_V] = v
            e_water += p_water * dt
        pbus = ebus / tio
        # boost stages: regulated intermediate and bus voltages, device drop on each inductor current
        il2 = pbus / (vmid - vbd) if pbus >= 0.0 else pbus / (vmid + vbd)
        p_mid = vmid * il2
        p_aux = P[P_PCTRL] + ppay
        ve = ext_v[j]
        if math.isnan(ve):
            i0 = X[X_IBAT]
            if i0 == 0.0:
                i0 = (p_mid + p_aux) / (nser * cell_ocv(CP, xc))
            ib, vb = _solve_pack_current(CP, xc, nser, mpar, p_mid, p_aux, vbd, i0)
            vmodel = vb
            if vb < nser * P[P_VMINCELL]:
                X[:] = bx
                XI[:] = bxi
                XI[XI_STATUS] = ST_COLLAPSE
                return j
        else:
            vb = ve
            vl = vb - vbd if p_mid >= 0.0 else vb + vbd
            ib = p_mid / vl + p_aux / vb
            e, r = cell_thevenin(CP, xc)
            vmodel = nser * (e - r * ib / mpar)
        il1 = p_mid / (vb - vbd) if p_mid >= 0.0 else p_mid / (vb + vbd)
        voc = nser * cell_ocv(CP, xc)
        cell_advance(CP, xc, ib / mpar, tio, P[P_AMB])
        X[X_IBAT] = ib
        X[X_VBAT] = vb
        X[X_PBUS] = pbus
        X[X_E_BUS] += ebus
        X[X_E_BAT] += vb * ib * tio
        X[X_Q_BAT] += ib * tio
        X[X_E_AUX] += p_aux * tio
        X[X_E_BOOST] += vbd * (abs(il1) + abs(il2)) * tio
        X[X_E_WATER] += e_water
        X[X_E_BATLOSS] += (voc - vmodel) * ib * tio
        XI[XI_PERIOD] += 1
        # checks
        status = ST_OK
        if not (
            math.isfinite(X[X_IQ])
            and math.isfinite(X[X_ID])
            and math.isfinite(X[X_WM])
            and math.isfinite(ib)
            and math.isfinite(v)
            and math.isfinite(xc[X_SOC])
        ):
            status = ST_NONFINITE
        elif X[X_IQ] * X[X_IQ] + X[X_ID] * X[X_ID] > 4.0 * imax * imax:
            status = ST_RUNAWAY
        elif abs(ib) > P[P_IPACKMAX]:
            status = ST_PACK_TRIP
        if status != ST_OK:
            X[:] = bx
            XI[:] = bxi
            XI[XI_STATUS] = status
            return j
        o = out[j]
        o[0] = XI[XI_K] * h
        o[1] = v
        o[2] = vcmd
        o[3] = wm
        o[4] = te
        o[5] = X[X_IQ]
        o[6] = X[X_ID]
        o[7] = pbus
        o[8] = vb * ib
        o[9] = ib
        o[10] = vb
        o[11] = xc[X_SOC]
        o[12] = xc[X_TEMP]
        o[13] = ppay
        o[14] = vmodel
        o[15] = teref
        if xc[X_SOC] <= P[P_SOCSTOP]:
            XI[XI_STATUS] = ST_SOC_STOP
            return j + 1
    return n_periods


def empty_state() -> tuple[np.ndarray, np.ndarray]:
    return np.zeros(X_SIZE), np.zeros(XI_SIZE, dtype=np.int64)


__all__ = ['advance_periods', 'OUT_COLUMNS', 'COL', 'N_OUT', 'STATUS_TEXT', 'X_QOUT']
