"""Compiled HEV plant kernel (numba, ``nogil``): induction machine FOC drive, transmission, vehicle,
driver, pack. docs/models.md, HEV section; the cell equations come from :mod:`hail_sim.battery`, the
status codes and the per-period structure from :mod:`hail_sim.uuv_kernel`.

State arrays as the UUV kernel: ``X`` (float64, :data:`X_SIZE`), ``XI`` (int64, :data:`XI_SIZE`:
step index ``k``, the three switch states, the schedule segment, the period counter, the status,
the gear, the step at which a shift's torque interruption ends, the shift count); ``t = k h``.
``P[P_PP]`` (pole pairs), ``P[P_HRCDA]`` (0.5 rho Cd A) and ``X[X_TH]`` (rotor electrical angle)
sit at the same indices as in the UUV kernel, and the first :data:`N_COMMON` output columns are the
UUV kernel's columns in its order, so code written against the UUV layout reads the HEV plant too.

Per I/O period (both fidelities): the driver (velocity PI on the schedule plus the schedule's
acceleration times the effective mass) gives a wheel force demand; positive: motor torque through
the engaged gear (torque and constant-power limits); negative: regenerative torque within the power,
pack-charge-current and low-speed limits, the rest from the friction brakes. Shift logic on motor
speed (up/down thresholds, one shift per torque interruption). The torque command becomes indirect
rotor-flux-oriented current references (i_ds* = lambda_r*/Lm, i_qs* from Te*, slip frequency),
rotor flux lambda_r* = rated below base speed, rated * base/speed above. Then ``n_sub`` plant steps,
then the pack: the bus is the pack, so the period's mean bus power plus the accessories is drawn at
the pack terminal voltage (internal pack, solved exactly, or an external value).

Per plant step:
- ``switching`` (mode 0): abc hysteresis current control around the references rotated by the
  field angle, inverter pole voltages from the bus (previous period's pack voltage) with conduction
  drops, the 5th-order machine in the stationary frame (stator and rotor flux linkages; speed frozen
  over the step) by the trapezoidal rule (A-stable, exact energy bookkeeping with the step's mean
  currents), rigid driveline and vehicle mechanics (explicit, mean torque of the step).
- ``averaged`` (mode 1): ideal current-regulated inverter (stator current = reference in the
  field frame), the rotor flux in the field frame by its exact ZOH solution (so orientation transients
  and flux build-up are kept), quasi-steady losses, the mean conduction loss of a sinusoidal current.

Caching: numba's cache watches this file only; after editing battery.py or the constants imported
from uuv_kernel.py, touch this file (or remove ``__pycache__/hev_kernel*.nb*``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .battery import X_SIZE as CELL_X_SIZE, X_SOC, X_TEMP, cell_advance, cell_ocv, cell_thevenin
from .uuv_kernel import (
    MODE_AVERAGED,
    MODE_SWITCHING,
    OUT_COLUMNS as UUV_OUT_COLUMNS,
    ST_COLLAPSE,
    ST_NONFINITE,
    ST_OK,
    ST_PACK_TRIP,
    ST_RUNAWAY,
    ST_SOC_STOP,
    STATUS_TEXT,
    hysteresis_inverter,
)

# ---- parameter array P ------------------------------------------------------------------------
P_H = 0
P_TIO = 1
P_RS = 2
P_RR = 3
P_LM = 4
P_LS = 5
P_PP = 6  # pole pairs (same index as the UUV kernel)
P_JM = 7
P_LR = 8
P_LAMR = 9  # rated rotor flux
P_WBASE = 10  # base shaft speed
P_TMAX = 11
P_PMAX = 12
P_IMAX = 13
P_BAND = 14
P_RIGBT = 15
P_VIGBT = 16
P_KP = 17
P_KI = 18
P_MASS = 19
P_RW = 20
P_HRCDA = 21  # 0.5 rho Cd A (same index as the UUV kernel)
P_CRR = 22
P_GRAV = 23
P_FD = 24
P_ETAFD = 25
P_NGEAR = 26
P_UPSHIFT = 27
P_DNSHIFT = 28
P_TSHIFT = 29
P_JW = 30
P_PREGEN = 31
P_IREGEN = 32
P_VREGEN = 33
P_TBRAKE = 34  # friction brake torque, all wheels
P_FMAX = 35
P_PACC = 36
P_NSER = 37
P_MPAR = 38
P_AMB = 39
P_IPACKMAX = 40
P_VMINCELL = 41
P_SOCSTOP = 42
P_GRADE = 43
P_FF = 44
P_WMAX = 45
P_RIPPLE = 62  # 1: the averaged plant books the switching plant's mean hysteresis-ripple losses
P_TRIM = 63  # mean-current trim gain per I/O period (switching; 0 = plain hysteresis)
P_RATIO0 = 46  # 8 gear ratios
P_ETA0 = 54  # 8 gear efficiencies
P_SIZE = 64
MAX_GEARS = 8

# ---- float state X ----------------------------------------------------------------------------
X_LSA = 0  # stator flux, stationary alpha (switching) / unused (averaged)
X_LSB = 1
X_WM = 2  # motor shaft speed
X_TH = 3  # rotor electrical angle (telemetry; same index as the UUV kernel)
X_LRA = 4  # rotor flux: stationary alpha/beta (switching), field-frame d/q (averaged)
X_LRB = 5
X_CE = 6  # cos / sin of the field angle theta_e
X_SE = 7
X_V = 8  # vehicle speed
X_INT = 9
X_IDREF = 10
X_IQREF = 11
X_TEREF = 12
X_IBAT = 13
X_VBAT = 14
X_DIST = 15
X_FBRAKE = 16
X_LAMREF = 17
X_WSL = 18
X_E_BAT = 19
X_E_BUS = 20
X_Q_BAT = 21
X_E_ACC = 22
X_E_CUS = 23
X_E_CUR = 24
X_E_INV = 25
X_E_SHAFT = 26
X_E_TRANS = 27
X_E_WHEEL = 28
X_E_AERO = 29
X_E_ROLL = 30
X_E_GRADE = 31
X_E_BRAKE = 32
X_E_SHIFT = 33
X_E_BATLOSS = 34
X_E_REGEN = 35  # energy into the pack while charging (negative part of v i)
X_ERR2 = 36  # integral of (v - v_cmd)^2 dt
X_TE = 37  # last mean electromagnetic torque
X_WMAG = 38  # magnetic energy at the end of the last period (averaged bookkeeping)
X_FCMD = 39
X_DTRIM = 40  # field-frame reference trims of the hysteresis loop (switching)
X_QTRIM = 41
X_E_SHAFT_ABS = 42  # integral of |Te omega_m|: the power through the driveline either way
X_CELL = 43
X_SIZE = X_CELL + CELL_X_SIZE

# ---- int state XI -----------------------------------------------------------------------------
XI_K = 0
XI_SA = 1
XI_SB = 2
XI_SC = 3
XI_SEG = 4
XI_PERIOD = 5
XI_STATUS = 6
XI_GEAR = 7  # 0-based
XI_SHIFT_END = 8
XI_NSHIFT = 9
XI_SIZE = 10

# ---- output columns: the UUV kernel's, then the HEV's own -------------------------------------
N_COMMON = len(UUV_OUT_COLUMNS)
OUT_COLUMNS = UUV_OUT_COLUMNS + ('gear', 'lambda_r', 'f_brake', 'f_cmd', 'distance', 'grade', 'p_acc')
N_OUT = len(OUT_COLUMNS)
COL = {name: i for i, name in enumerate(OUT_COLUMNS)}
# in the common columns: 'iq'/'id' are the field-frame stator currents, 'p_payload' the accessories,
# 'torque_cmd' the motor torque command

SQ3_2 = math.sqrt(3.0) / 2.0
INV_SQ3 = 1.0 / math.sqrt(3.0)
TWO_PI = 2.0 * math.pi


@njit(cache=True, nogil=True)
def schedule_at(t, sp_t, sp_v, sp_g, seg):
    """Speed, its slope and the grade at ``t`` (linear between points), with a cached segment."""
    n = sp_t.shape[0]
    if t >= sp_t[n - 1]:
        return sp_v[n - 1], 0.0, sp_g[n - 1], n - 2
    while seg < n - 2 and t >= sp_t[seg + 1]:
        seg += 1
    while seg > 0 and t < sp_t[seg]:
        seg -= 1
    dt = sp_t[seg + 1] - sp_t[seg]
    slope = (sp_v[seg + 1] - sp_v[seg]) / dt
    f = (t - sp_t[seg]) / dt
    g = sp_g[seg] + f * (sp_g[seg + 1] - sp_g[seg])
    return sp_v[seg] + f * (sp_v[seg + 1] - sp_v[seg]), slope, g, seg


@njit(cache=True, nogil=True)
def gear_ratio(P, gear):
    return P[P_RATIO0 + gear] * P[P_FD]


@njit(cache=True, nogil=True)
def gear_efficiency(P, gear):
    return P[P_ETA0 + gear] * P[P_ETAFD]


@njit(cache=True, nogil=True)
def effective_mass(P, gear):
    """Vehicle mass plus wheel and rotor inertia reflected to the road at ``gear``."""
    g = gear_ratio(P, gear)
    rw = P[P_RW]
    return P[P_MASS] + (P[P_JW] + P[P_JM] * g * g) / (rw * rw)


@njit(cache=True, nogil=True)
def wheel_force(te, g, eta, rw):
    """Tractive force at the wheels from motor torque ``te`` (forward driving: the power flows
    motor -> wheels when te > 0 and wheels -> motor when te < 0; the driveline loses 1 - eta of it)."""
    if te >= 0.0:
        return te * g * eta / rw
    return te * g / (eta * rw)


@njit(cache=True, nogil=True)
def road_forces(P, v, grade):
    """Aerodynamic, rolling and grade forces opposing motion at speed ``v`` (>= 0)."""
    th = math.atan(grade)
    mg = P[P_MASS] * P[P_GRAV]
    f_aero = P[P_HRCDA] * v * v
    f_roll = P[P_CRR] * mg * math.cos(th) if v > 0.0 else 0.0
    f_grade = mg * math.sin(th)
    return f_aero, f_roll, f_grade


@njit(cache=True, nogil=True)
def torque_limit(P, wm):
    """Motor torque limit: constant below base speed, constant power above."""
    w = abs(wm)
    if w <= P[P_WBASE]:
        return P[P_TMAX]
    return min(P[P_TMAX], P[P_PMAX] / w)


@njit(cache=True, nogil=True)
def flux_command(P, wm):
    """Rotor flux command: rated below base speed, rated * base / speed above (field weakening)."""
    w = abs(wm)
    if w <= P[P_WBASE]:
        return P[P_LAMR]
    return P[P_LAMR] * P[P_WBASE] / w


@njit(cache=True, nogil=True)
def _shift_sync(P, X, XI, new_gear):
    """Engage ``new_gear``: the synchroniser brings rotor and vehicle to a common speed conserving
    momentum at the wheels; the kinetic energy lost is booked as shift loss."""
    rw = P[P_RW]
    g1 = gear_ratio(P, new_gear)
    v = X[X_V]
    wm0 = X[X_WM]
    mv = P[P_MASS] + P[P_JW] / (rw * rw)
    jm = P[P_JM]
    ke0 = 0.5 * mv * v * v + 0.5 * jm * wm0 * wm0
    p = mv * v + jm * wm0 * g1 / rw
    v1 = p / (mv + jm * g1 * g1 / (rw * rw))
    wm1 = g1 * v1 / rw
    ke1 = 0.5 * mv * v1 * v1 + 0.5 * jm * wm1 * wm1
    X[X_E_SHIFT] += ke0 - ke1
    X[X_V] = v1
    X[X_WM] = wm1
    XI[XI_GEAR] = new_gear
    XI[XI_NSHIFT] += 1


@njit(cache=True, nogil=True)
def _steps_switching(P, X, XI, vdc, ids_c, iqs_c, wsl, f_brake, grade, n_sub):
    h = P[P_H]
    rs = P[P_RS]
    rr = P[P_RR]
    lm = P[P_LM]
    ls = P[P_LS]
    lr = P[P_LR]
    pp = P[P_PP]
    band = P[P_BAND]
    vf = P[P_VIGBT]
    rig = P[P_RIGBT]
    rw = P[P_RW]
    gear = XI[XI_GEAR]
    g = gear_ratio(P, gear)
    eta = gear_efficiency(P, gear)
    h_m = h / effective_mass(P, gear)
    g_rw = g / rw
    dd = ls * lr - lm * lm
    kte = 1.5 * pp * lm / lr
    # trapezoidal rule on d[ls, lr]/dt = A [ls, lr] + [v, 0] (complex space vectors, alpha + j beta)
    a11 = -rs * lr / dd
    a12 = rs * lm / dd
    a21 = rr * lm / dd
    a22 = -rr * ls / dd
    hh = 0.5 * h
    m11 = 1.0 - hh * a11
    m12 = -hh * a12
    m21 = -hh * a21
    p11 = 1.0 + hh * a11
    p12 = hh * a12
    p21 = hh * a21
    lsa = X[X_LSA]
    lsb = X[X_LSB]
    lra = X[X_LRA]
    lrb = X[X_LRB]
    v = X[X_V]
    wm = X[X_WM]
    th = X[X_TH]
    ce = X[X_CE]
    se = X[X_SE]
    sa = XI[XI_SA]
    sb = XI[XI_SB]
    sc = XI[XI_SC]
    mg = P[P_MASS] * P[P_GRAV]
    thg = math.atan(grade)
    f_roll0 = P[P_CRR] * mg * math.cos(thg)
    f_grade = mg * math.sin(thg)
    hrcda = P[P_HRCDA]
    # hysteresis references: the commands plus the mean-current trims (field frame)
    ids = ids_c + X[X_DTRIM]
    iqs = iqs_c + X[X_QTRIM]
    sum_d = 0.0
    sum_q = 0.0
    ebus = 0.0
    einv = 0.0
    ecus = 0.0
    ecur = 0.0
    esh = 0.0
    eabs = 0.0
    etr = 0.0
    ewh = 0.0
    eaero = 0.0
    eroll = 0.0
    egr = 0.0
    ebr = 0.0
    te_sum = 0.0
    for _ in range(n_sub):
        isa = (lr * lsa - lm * lra) / dd
        isb = (lr * lsb - lm * lrb) / dd
        ia = isa
        ib = -0.5 * isa + SQ3_2 * isb
        ic = -ia - ib
        # reference (ids + j iqs) e^{j theta_e}
        ra_ = ids * ce - iqs * se
        rb_ = ids * se + iqs * ce
        ra = ra_
        rb = -0.5 * ra_ + SQ3_2 * rb_
        rc = -ra - rb
        sa, sb, sc, va, vb, vc, da, db, dc = hysteresis_inverter(ia, ib, ic, ra, rb, rc, band, sa, sb, sc,
                                                                 rig, vf, vdc)
        val = (2.0 * va - vb - vc) * (1.0 / 3.0)
        vbe = (vb - vc) * INV_SQ3
        wr = pp * wm
        # (I - h/2 A) x1 = (I + h/2 A) x0 + h [v, 0], a22 -> a22 + j wr
        r1a = p11 * lsa + p12 * lra + h * val
        r1b = p11 * lsb + p12 * lrb + h * vbe
        p22r = 1.0 + hh * a22
        p22i = hh * wr
        r2a = p21 * lsa + p22r * lra - p22i * lrb
        r2b = p21 * lsb + p22r * lrb + p22i * lra
        m22r = 1.0 - hh * a22
        m22i = -hh * wr
        # det = m11 m22 - m12 m21 (complex); x1 = [m22 r1 - m12 r2, m11 r2 - m21 r1] / det
        detr = m11 * m22r - m12 * m21
        deti = m11 * m22i
        inv = 1.0 / (detr * detr + deti * deti)
        nr = m22r * r1a - m22i * r1b - m12 * r2a
        ni = m22r * r1b + m22i * r1a - m12 * r2b
        lsa1 = (nr * detr + ni * deti) * inv
        lsb1 = (ni * detr - nr * deti) * inv
        nr = m11 * r2a - m21 * r1a
        ni = m11 * r2b - m21 * r1b
        lra1 = (nr * detr + ni * deti) * inv
        lrb1 = (ni * detr - nr * deti) * inv
        # mean fluxes and currents of the step (trapezoid: exact energy bookkeeping)
        lsam = 0.5 * (lsa + lsa1)
        lsbm = 0.5 * (lsb + lsb1)
        lram = 0.5 * (lra + lra1)
        lrbm = 0.5 * (lrb + lrb1)
        isam = (lr * lsam - lm * lram) / dd
        isbm = (lr * lsbm - lm * lrbm) / dd
        iram = (ls * lram - lm * lsam) / dd
        irbm = (ls * lrbm - lm * lsbm) / dd
        sum_d += isam * ce + isbm * se
        sum_q += isbm * ce - isam * se
        iam = isam
        ibm = -0.5 * isam + SQ3_2 * isbm
        icm = -iam - ibm
        ebus += vdc * (sa * iam + sb * ibm + sc * icm)
        einv += da * iam + db * ibm + dc * icm
        ecus += isam * isam + isbm * isbm
        ecur += iram * iram + irbm * irbm
        te = kte * (lram * isbm - lrbm * isam)
        te_sum += te
        lsa = lsa1
        lsb = lsb1
        lra = lra1
        lrb = lrb1
        # driveline and vehicle (rigid in gear), explicit
        fw = wheel_force(te, g, eta, rw)
        f_aero = hrcda * v * v
        f_roll = f_roll0 if v > 0.0 else 0.0
        esh += te * wm
        eabs += abs(te * wm)
        ewh += fw * v
        etr += te * wm - fw * v
        eaero += f_aero * v
        eroll += f_roll * v
        egr += f_grade * v
        ebr += f_brake * v
        v1 = v + h_m * (fw - f_aero - f_roll - f_grade - f_brake)
        if v1 < 0.0:
            v1 = 0.0
        v = v1
        wm = g_rw * v
        # field angle (rotor speed + commanded slip) and rotor angle
        dth = (wr + wsl) * h
        d2 = dth * dth
        cd = 1.0 - d2 * (0.5 - d2 * (1.0 / 24.0))
        sd = dth * (1.0 - d2 * (1.0 / 6.0 - d2 * (1.0 / 120.0)))
        ce, se = ce * cd - se * sd, se * cd + ce * sd
        th += wr * h
    # renormalise the rotation (round-off drift of the incremental update)
    nrm = 1.0 / math.sqrt(ce * ce + se * se)
    X[X_CE] = ce * nrm
    X[X_SE] = se * nrm
    X[X_TH] = th % TWO_PI
    X[X_LSA] = lsa
    X[X_LSB] = lsb
    X[X_LRA] = lra
    X[X_LRB] = lrb
    X[X_V] = v
    X[X_WM] = wm
    XI[XI_SA] = sa
    XI[XI_SB] = sb
    XI[XI_SC] = sc
    # trim: the hysteresis band leaves a mean error in the field-frame currents (it depends on the
    # back-EMF and the bus); integrate it out at the I/O rate, within one band
    kt = P[P_TRIM]
    if kt > 0.0:
        X[X_DTRIM] = min(max(X[X_DTRIM] + kt * (ids_c - sum_d / n_sub), -band), band)
        X[X_QTRIM] = min(max(X[X_QTRIM] + kt * (iqs_c - sum_q / n_sub), -band), band)
    X[X_E_CUS] += 1.5 * rs * ecus * h
    X[X_E_CUR] += 1.5 * rr * ecur * h
    X[X_E_INV] += einv * h
    X[X_E_SHAFT] += esh * h
    X[X_E_SHAFT_ABS] += eabs * h
    X[X_E_TRANS] += etr * h
    X[X_E_WHEEL] += ewh * h
    X[X_E_AERO] += eaero * h
    X[X_E_ROLL] += eroll * h
    X[X_E_GRADE] += egr * h
    X[X_E_BRAKE] += ebr * h
    return ebus * h, te_sum / n_sub


@njit(cache=True, nogil=True)
def magnetic_energy_field_frame(P, ids, iqs, lrd, lrq):
    """(3/4) Re(lambda_s conj(i_s) + lambda_r conj(i_r)) from field-frame stator current and rotor
    flux (averaged plant bookkeeping)."""
    lm = P[P_LM]
    lr = P[P_LR]
    ls = P[P_LS]
    ird = (lrd - lm * ids) / lr
    irq = (lrq - lm * iqs) / lr
    lsd = ls * ids + lm * ird
    lsq = ls * iqs + lm * irq
    return 0.75 * (lsd * ids + lsq * iqs + lrd * ird + lrq * irq)


@njit(cache=True, nogil=True)
def _steps_averaged(P, X, XI, ids, iqs, wsl, f_brake, grade, n_sub):
    h = P[P_H]
    rs = P[P_RS]
    rr = P[P_RR]
    lm = P[P_LM]
    lr = P[P_LR]
    pp = P[P_PP]
    vf = P[P_VIGBT]
    rig = P[P_RIGBT]
    rw = P[P_RW]
    gear = XI[XI_GEAR]
    g = gear_ratio(P, gear)
    eta = gear_efficiency(P, gear)
    h_m = h / effective_mass(P, gear)
    g_rw = g / rw
    kte = 1.5 * pp * lm / lr
    i2 = ids * ids + iqs * iqs
    amp = math.sqrt(i2)
    pinv = 3.0 * (vf * (2.0 / math.pi) * amp + 0.5 * rig * i2)
    # field-frame rotor flux: d lr/dt = (rr/lr)(lm is - lr) - j wsl lr, exact over a step
    alpha = rr / lr
    den = alpha * alpha + wsl * wsl
    # steady state lr_inf = alpha lm is / (alpha + j wsl)
    sr = alpha * lm * ids
    si = alpha * lm * iqs
    linf_d = (sr * alpha + si * wsl) / den
    linf_q = (si * alpha - sr * wsl) / den
    dec = math.exp(-alpha * h)
    ec = dec * math.cos(wsl * h)
    es = -dec * math.sin(wsl * h)
    lrd = X[X_LRA]
    lrq = X[X_LRB]
    v = X[X_V]
    wm = X[X_WM]
    th = X[X_TH]
    mg = P[P_MASS] * P[P_GRAV]
    thg = math.atan(grade)
    f_roll0 = P[P_CRR] * mg * math.cos(thg)
    f_grade = mg * math.sin(thg)
    hrcda = P[P_HRCDA]
    ecur = 0.0
    esh = 0.0
    eabs = 0.0
    etr = 0.0
    ewh = 0.0
    eaero = 0.0
    eroll = 0.0
    egr = 0.0
    ebr = 0.0
    te_sum = 0.0
    for _ in range(n_sub):
        ird = (lrd - lm * ids) / lr
        irq = (lrq - lm * iqs) / lr
        ecur += ird * ird + irq * irq
        te = kte * (lrd * iqs - lrq * ids)
        te_sum += te
        fw = wheel_force(te, g, eta, rw)
        f_aero = hrcda * v * v
        f_roll = f_roll0 if v > 0.0 else 0.0
        esh += te * wm
        eabs += abs(te * wm)
        ewh += fw * v
        etr += te * wm - fw * v
        eaero += f_aero * v
        eroll += f_roll * v
        egr += f_grade * v
        ebr += f_brake * v
        v1 = v + h_m * (fw - f_aero - f_roll - f_grade - f_brake)
        if v1 < 0.0:
            v1 = 0.0
        th += pp * wm * h
        v = v1
        wm = g_rw * v
        dd_ = lrd - linf_d
        dq_ = lrq - linf_q
        lrd = linf_d + ec * dd_ - es * dq_
        lrq = linf_q + ec * dq_ + es * dd_
    X[X_LRA] = lrd
    X[X_LRB] = lrq
    X[X_V] = v
    X[X_WM] = wm
    X[X_TH] = th % TWO_PI
    # hysteresis ripple of the switching inverter: each phase current sweeps the band as a triangle
    # (rms band/sqrt(3)); the ripple flows through the transient inductance, in the rotor as
    # -(Lm/Lr) of the stator ripple: sum over phases r i^2 = r band^2
    b2 = P[P_BAND] * P[P_BAND] * P[P_RIPPLE]
    e_cus = (1.5 * rs * i2 + rs * b2) * h * n_sub
    e_cur = 1.5 * rr * ecur * h + rr * (lm / lr) * (lm / lr) * b2 * h * n_sub
    e_inv = pinv * h * n_sub
    e_sh = esh * h
    w_mag = magnetic_energy_field_frame(P, ids, iqs, lrd, lrq)
    ebus = e_cus + e_cur + e_inv + e_sh + (w_mag - X[X_WMAG])
    X[X_WMAG] = w_mag
    X[X_E_CUS] += e_cus
    X[X_E_CUR] += e_cur
    X[X_E_INV] += e_inv
    X[X_E_SHAFT] += e_sh
    X[X_E_SHAFT_ABS] += eabs * h
    X[X_E_TRANS] += etr * h
    X[X_E_WHEEL] += ewh * h
    X[X_E_AERO] += eaero * h
    X[X_E_ROLL] += eroll * h
    X[X_E_GRADE] += egr * h
    X[X_E_BRAKE] += ebr * h
    return ebus, te_sum / n_sub


@njit(cache=True, nogil=True)
def stator_current_field_frame(P, X, mode):
    """(i_ds, i_qs) in the field frame: from the stationary fluxes (switching) or the reference."""
    if mode == MODE_AVERAGED:
        return X[X_IDREF], X[X_IQREF]
    lm = P[P_LM]
    lr = P[P_LR]
    dd = P[P_LS] * lr - lm * lm
    isa = (lr * X[X_LSA] - lm * X[X_LRA]) / dd
    isb = (lr * X[X_LSB] - lm * X[X_LRB]) / dd
    ce = X[X_CE]
    se = X[X_SE]
    return isa * ce + isb * se, -isa * se + isb * ce


@njit(cache=True, nogil=True)
def rotor_flux_magnitude(X):
    return math.sqrt(X[X_LRA] * X[X_LRA] + X[X_LRB] * X[X_LRB])


@njit(cache=True, nogil=True)
def advance_periods(mode, P, CP, X, XI, sp_t, sp_v, sp_g, n_sub, n_periods, ext_v, out, bx, bxi):
    """Advance ``n_periods`` I/O periods of ``n_sub`` steps. ``ext_v[j]``: external pack voltage for
    period j (NaN: the internal pack). Writes ``out[j, :]``; returns the periods completed. On a
    numerical failure the state is restored to the start of the failing period and ``XI[XI_STATUS]``
    says why (the UUV kernel's codes)."""
    h = P[P_H]
    tio = P[P_TIO]
    nser = P[P_NSER]
    mpar = P[P_MPAR]
    rw = P[P_RW]
    xc = X[X_CELL : X_CELL + CELL_X_SIZE]
    ngear = int(P[P_NGEAR])
    for j in range(n_periods):
        bx[:] = X
        bxi[:] = XI
        k0 = XI[XI_K]
        t0 = k0 * h
        vcmd, acmd, grade_c, seg = schedule_at(t0 + tio, sp_t, sp_v, sp_g, XI[XI_SEG])
        XI[XI_SEG] = seg
        grade = grade_c + P[P_GRADE]
        # pack voltage seen by the inverter this period: external value or the twin's last voltage
        ve = ext_v[j]
        vdc = ve if not math.isnan(ve) else X[X_VBAT]
        # gear: shift on motor speed, one shift per torque interruption
        gear = XI[XI_GEAR]
        if k0 >= XI[XI_SHIFT_END]:
            wm = X[X_WM]
            new = gear
            if wm > P[P_UPSHIFT] and gear < ngear - 1:
                new = gear + 1
            elif wm < P[P_DNSHIFT] and gear > 0:
                new = gear - 1
            if new != gear:
                _shift_sync(P, X, XI, new)
                XI[XI_SHIFT_END] = k0 + int(round(P[P_TSHIFT] / h))
                gear = new
        interrupted = k0 < XI[XI_SHIFT_END]
        g = gear_ratio(P, gear)
        eta = gear_efficiency(P, gear)
        wm = X[X_WM]
        v = X[X_V]
        # driver: velocity PI (+ schedule acceleration feed-forward) -> wheel force demand
        err = vcmd - v
        fmax = P[P_FMAX]
        integ = X[X_INT]
        if not interrupted:
            integ = min(max(integ + P[P_KI] * err * tio, -fmax), fmax)
        fcmd = P[P_KP] * err + integ
        if P[P_FF] > 0.0:
            fa, fr, fg = road_forces(P, vcmd, grade)
            fcmd += effective_mass(P, gear) * acmd + fa + fr + fg
        fcmd = min(max(fcmd, -fmax), fmax)
        tlim = torque_limit(P, wm)
        f_brake = 0.0
        if interrupted:
            teref = 0.0
            if fcmd < 0.0:
                f_brake = min(-fcmd, P[P_TBRAKE] / rw)
        elif fcmd >= 0.0:
            teref = min(fcmd * rw / (g * eta), tlim)
        else:
            # regeneration within the torque, power and pack-charge-current limits, fading out at
            # low speed; the friction brakes take the rest
            p_lim = min(P[P_PREGEN], P[P_IREGEN] * vdc)
            t_reg = tlim
            if wm > 1e-6:
                t_reg = min(t_reg, p_lim / wm)
            fade = min(v / P[P_VREGEN], 1.0) if P[P_VREGEN] > 0.0 else 1.0
            t_reg *= fade
            teref = -min(-fcmd * rw * eta / g, t_reg)
            f_regen = -teref * g / (eta * rw)
            f_brake = min(-fcmd - f_regen, P[P_TBRAKE] / rw)
            if f_brake < 0.0:
                f_brake = 0.0
        # indirect rotor-flux-oriented control with field weakening
        lam = flux_command(P, wm)
        lm = P[P_LM]
        lr = P[P_LR]
        ids = lam / lm
        iqs = teref / (1.5 * P[P_PP] * (lm / lr) * lam)
        imax = P[P_IMAX]
        iq_lim = math.sqrt(max(imax * imax - ids * ids, 0.0))
        iqs = min(max(iqs, -iq_lim), iq_lim)
        wsl = P[P_RR] * lm * iqs / (lr * lam)
        X[X_INT] = integ
        X[X_TEREF] = teref
        X[X_IDREF] = ids
        X[X_IQREF] = iqs
        X[X_LAMREF] = lam
        X[X_WSL] = wsl
        X[X_FBRAKE] = f_brake
        X[X_FCMD] = fcmd
        v_start = X[X_V]
        if mode == MODE_SWITCHING:
            ebus, te = _steps_switching(P, X, XI, vdc, ids, iqs, wsl, f_brake, grade, n_sub)
        else:
            ebus, te = _steps_averaged(P, X, XI, ids, iqs, wsl, f_brake, grade, n_sub)
        XI[XI_K] += n_sub
        X[X_TE] = te
        v = X[X_V]
        X[X_DIST] += 0.5 * (v_start + v) * tio
        X[X_ERR2] += (v - vcmd) * (v - vcmd) * tio
        pbus = ebus / tio
        p_tot = pbus + P[P_PACC]
        # the pack: bus tied directly to it; V = n (E - R I / m), V I = p_tot
        if math.isnan(ve):
            e, r = cell_thevenin(CP, xc)
            vo = nser * e
            rp = nser * r / mpar
            disc = vo * vo - 4.0 * rp * p_tot
            if disc <= 0.0:
                X[:] = bx
                XI[:] = bxi
                XI[XI_STATUS] = ST_COLLAPSE
                return j
            ib = 2.0 * p_tot / (vo + math.sqrt(disc))
            vb = vo - rp * ib
            vmodel = vb
            if vb < nser * P[P_VMINCELL]:
                X[:] = bx
                XI[:] = bxi
                XI[XI_STATUS] = ST_COLLAPSE
                return j
        else:
            vb = ve
            ib = p_tot / vb
            e, r = cell_thevenin(CP, xc)
            vmodel = nser * (e - r * ib / mpar)
        voc = nser * cell_ocv(CP, xc)
        cell_advance(CP, xc, ib / mpar, tio, P[P_AMB])
        X[X_IBAT] = ib
        X[X_VBAT] = vb
        X[X_E_BUS] += ebus
        X[X_E_BAT] += vb * ib * tio
        if ib < 0.0:
            X[X_E_REGEN] -= vb * ib * tio
        X[X_Q_BAT] += ib * tio
        X[X_E_ACC] += P[P_PACC] * tio
        X[X_E_BATLOSS] += (voc - vmodel) * ib * tio
        XI[XI_PERIOD] += 1
        ids_a, iqs_a = stator_current_field_frame(P, X, mode)
        status = ST_OK
        if not (
            math.isfinite(X[X_LSA])
            and math.isfinite(X[X_LRA])
            and math.isfinite(X[X_LRB])
            and math.isfinite(v)
            and math.isfinite(ib)
            and math.isfinite(xc[X_SOC])
        ):
            status = ST_NONFINITE
        elif ids_a * ids_a + iqs_a * iqs_a > 4.0 * imax * imax:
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
        o[3] = X[X_WM]
        o[4] = te
        o[5] = iqs_a
        o[6] = ids_a
        o[7] = pbus
        o[8] = vb * ib
        o[9] = ib
        o[10] = vb
        o[11] = xc[X_SOC]
        o[12] = xc[X_TEMP]
        o[13] = P[P_PACC]
        o[14] = vmodel
        o[15] = teref
        o[16] = XI[XI_GEAR] + 1
        o[17] = rotor_flux_magnitude(X)
        o[18] = f_brake
        o[19] = fcmd
        o[20] = X[X_DIST]
        o[21] = grade
        o[22] = P[P_PACC]
        if xc[X_SOC] <= P[P_SOCSTOP]:
            XI[XI_STATUS] = ST_SOC_STOP
            return j + 1
    return n_periods


def empty_state() -> tuple[np.ndarray, np.ndarray]:
    return np.zeros(X_SIZE), np.zeros(XI_SIZE, dtype=np.int64)


__all__ = [
    'advance_periods',
    'OUT_COLUMNS',
    'COL',
    'N_OUT',
    'N_COMMON',
    'STATUS_TEXT',
    'MODE_SWITCHING',
    'MODE_AVERAGED',
    'ST_SOC_STOP',
]
