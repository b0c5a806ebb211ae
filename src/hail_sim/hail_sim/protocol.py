"""Bench protocols: PyBaMM-style experiment strings, parsed and run as a current schedule (no rclpy).

The grammar is PyBaMM's experiment strings (pybamm.Experiment, docs.pybamm.org "Base Experiment
Class": "(Dis)charge at x A/C/W", "Rest", "Hold at x V", "for <time>", "until <circuit state>",
"for <time> or until <circuit state>"), so a protocol written for PyBaMM runs on the bench:

    Discharge at 1C until 3.0 V
    Rest for 1 hour
    Charge at C/2 until 4.2 V
    Hold at 4.2 V until C/50
    Discharge at 2 A for 10 s
    [Discharge at 1C for 6 minutes; Rest for 30 minutes] * 10     (PyBaMM's list times N)
    Repeat 10 times: Discharge at 1C for 6 minutes; Rest for 30 minutes

Steps are separated by new lines, ';' or ','; quotes are ignored (a pasted Python list parses).
Every figure is per cell, as PyBaMM simulates one cell: volts of one cell (the pack voltage over
the test pack's cells in series), amperes and watts of one cell (the pack's over its parallel
strings), C-rates against the test cell's capacity. Units: A, mA, C (1C, C/2, 0.5C), W, mW, V, mV;
times in s/sec/second(s), min/minute(s), h/hour(s).

A step ends at its first termination; a CC step that has neither a time nor a condition is refused
(it would never end), as is a condition that cannot end it ("Discharge ... until 4.2 V" ends only
when the voltage falls to it; a current condition belongs to a hold). `check_bench` refuses what
a bench cannot do: charging without a supply (and names the current the bench can source), a
current beyond its range.

:class:`ProtocolRun` runs the steps once per I/O period on the bench's measured pack voltage and
current (a lockstep exchange: the reply to period j decides the demand of period j+1). The CV
hold is an integral current controller on the measured voltage, ``I[k+1] = I[k] + g (V[k] - V_set)``
(discharge positive), with ``g = K / R_min``: over one period the pack answers a current step with
its ohmic resistance plus what its RC branches charge within the period, R (R_min: the lowest over
SOC). The bridge replies with its running median of the voltage, d = (w - 1) / 2 periods late
for a monotone voltage, so the error obeys ``e[k+1] = e[k] - K (R / R_min) e[k-d]``, stable for
``K R / R_min < 2 sin(pi / (2 (2 d + 1)))`` (0.209 for the emulated bench's w = 15; 2 for d = 0).
K is a quarter of that bound (:func:`cv_loop_gain`): stable for a pack resistance up to 4x R_min
(measured on the pack model: settled within 0.5 mV at 3.5x, oscillating at 4.5x). The RC branches'
slower charge is a slowly moving offset the integral action follows.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

# a hold at the cell's rated maximum regulates this far below it, and a charge to it ends there
# (cell): the current the hold starts from keeps the raw voltage rising while the lagged loop
# takes it down (the supervisor's limit is at the rating)
CV_MARGIN_V = 0.005
CV_SETTLED_V = 0.005         # a hold's current condition counts once it is within this of its voltage

_TIME_UNITS = {'s': 1.0, 'sec': 1.0, 'secs': 1.0, 'second': 1.0, 'seconds': 1.0,
               'min': 60.0, 'mins': 60.0, 'minute': 60.0, 'minutes': 60.0,
               'h': 3600.0, 'hr': 3600.0, 'hrs': 3600.0, 'hour': 3600.0, 'hours': 3600.0}
_NUM = r'[0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?'


class ProtocolError(ValueError):
    """A protocol that cannot be parsed or run: names the step and what is wrong."""


@dataclass(frozen=True)
class Quantity:
    """A magnitude with its kind: 'A' (amperes, per cell), 'C' (C-rate), 'W' (per cell), 'V'."""

    value: float
    unit: str

    def text(self) -> str:
        if self.unit == 'C' and self.value < 1:
            return f'C/{1 / self.value:g}'
        return f'{self.value:g} {self.unit}'


@dataclass(frozen=True)
class Step:
    """One step: ``kind`` discharge | charge | rest | hold; ``value`` its current/power (discharge
    and charge, positive) or voltage (hold); ``duration_s`` (None: none); ``until``: the
    conditions, each a Quantity (V or A/C)."""

    text: str
    kind: str
    value: Quantity | None = None
    duration_s: float | None = None
    until: tuple[Quantity, ...] = ()
    index: int = 0  # 1-based, in the expanded protocol


def _quantity(text: str, allowed: str, where: str) -> Quantity:
    """'1C', 'C/2', '0.5 C', '2 A', '200 mA', '3 W', '4.2 V', '4200 mV'."""
    s = text.strip()
    m = re.fullmatch(rf'C\s*/\s*({_NUM})', s, re.I)
    if m:
        q = Quantity(1.0 / float(m.group(1)), 'C')
    else:
        m = re.fullmatch(rf'({_NUM})\s*(mA|A|C|mW|W|mV|V)', s, re.I)
        if not m:
            raise ProtocolError(f'{where}: {text.strip()!r} is not a quantity (write e.g. 1C, C/2, '
                                f'2 A, 500 mA, 3 W, 4.2 V)')
        v, u = float(m.group(1)), m.group(2)
        unit = u[-1].upper()
        q = Quantity(v / 1000.0 if u[0] == 'm' else v, unit)
    if q.unit not in allowed:
        names = {'A': 'a current (A, mA)', 'C': 'a C-rate', 'W': 'a power (W, mW)', 'V': 'a voltage (V, mV)'}
        raise ProtocolError(f'{where}: {text.strip()!r} is {names[q.unit]}; expected '
                            + ' or '.join(names[u] for u in allowed))
    if not (math.isfinite(q.value) and q.value > 0):
        raise ProtocolError(f'{where}: {text.strip()!r} must be positive')
    return q


def _duration(text: str, where: str) -> float:
    m = re.fullmatch(rf'({_NUM})\s*([A-Za-z]+)', text.strip())
    if not m or m.group(2).lower() not in _TIME_UNITS:
        raise ProtocolError(f'{where}: {text.strip()!r} is not a time (write e.g. 10 s, 30 minutes, 1 hour)')
    d = float(m.group(1)) * _TIME_UNITS[m.group(2).lower()]
    if d <= 0:
        raise ProtocolError(f'{where}: the time must be positive, got {text.strip()!r}')
    return d


_STEP = re.compile(r'(?P<verb>discharge|charge|rest|hold)(?:\s+at\s+(?P<value>.+?))?'
                   r'(?:\s+for\s+(?P<dur>.+?))?(?:\s+(?:or\s+)?until\s+(?P<until>.+))?', re.I)


def parse_step(text: str, index: int = 0) -> Step:
    """One PyBaMM step string; ProtocolError names the step (`step 3 'Hold at 4.2 A': ...`)."""
    s = ' '.join(text.strip().strip('"\'').split())
    where = f'step {index} {s!r}' if index else f'step {s!r}'
    # PyBaMM's optional trailers: a temperature ("at 25oC") and a period ("(1 second period)")
    if re.search(r'\bperiod\)|\boC\b|\bat\s+' + _NUM + r'\s*K\b', s, re.I):
        raise ProtocolError(f'{where}: temperatures and recording periods are not bench settings (the '
                            f'bench records every I/O period): leave them out')
    if re.match(r'run\b', s, re.I):
        raise ProtocolError(f'{where}: drive cycles ("Run ...") are trials on the bench: use hail trial')
    m = _STEP.fullmatch(s)
    if not m:
        raise ProtocolError(f'{where}: not a step; write "Discharge at 1C until 3.0 V", "Charge at C/2 '
                            f'until 4.2 V", "Hold at 4.2 V until C/50", "Rest for 1 hour"')
    verb = m.group('verb').lower()
    value = m.group('value')
    dur = _duration(m.group('dur'), where) if m.group('dur') else None
    until_text = m.group('until')
    if verb == 'rest':
        if value:
            raise ProtocolError(f'{where}: a rest has no "at"; write "Rest for 1 hour"')
        if until_text:
            raise ProtocolError(f'{where}: a rest ends after a time only ("Rest for 30 minutes")')
        if dur is None:
            raise ProtocolError(f'{where}: a rest needs "for <time>"')
        return Step(s, 'rest', None, dur, (), index)
    if not value:
        raise ProtocolError(f'{where}: {verb} needs "at <{"voltage" if verb == "hold" else "current"}>"')
    # a hold ends on a current, a charge or discharge on a voltage
    q = _quantity(value, 'V' if verb == 'hold' else 'ACW', where)
    ends = 'AC' if verb == 'hold' else 'V'
    until = tuple(_quantity(u, ends, where) for u in re.split(r'\s+or\s+', until_text or '') if u)
    if dur is None and not until:
        raise ProtocolError(f'{where}: it would never end: add "for <time>" or "until <'
                            + ('current' if verb == 'hold' else 'voltage') + '>"')
    return Step(s, verb, q, dur, until, index)


def _split(text: str) -> list:
    """Top-level items: step strings and ('repeat', n, items), from the protocol text."""
    items, buf, i = [], '', 0
    text = text.replace('\r', '')

    def flush():
        nonlocal buf
        if buf.strip().strip('"\''):
            items.append(buf)
        buf = ''

    while i < len(text):
        c = text[i]
        if c == '[' or (c == '(' and re.match(r'[^()]*\)\s*\*', text[i + 1:])):
            close = {'[': ']', '(': ')'}[c]
            depth, j = 0, i
            while j < len(text):
                if text[j] in '[(':
                    depth += 1
                elif text[j] in '])':
                    depth -= 1
                    if depth == 0:
                        break
                j += 1
            if j >= len(text) or text[j] != close:
                raise ProtocolError(f'unbalanced {c!r} at character {i + 1}')
            inner = text[i + 1:j]
            m = re.match(r'\s*\*\s*([0-9]+)', text[j + 1:])
            if buf.strip():
                raise ProtocolError(f'{buf.strip()!r} before {c!r}: separate steps with new lines, '
                                    f'";" or ","')
            items.append(('repeat', int(m.group(1)) if m else 1, _split(inner)))
            i = j + 1 + (m.end() if m else 0)
            continue
        if c in ';,\n':
            flush()
        else:
            buf += c
        i += 1
    flush()
    return items


def _expand(items, texts: list[str]) -> None:
    for it in items:
        if isinstance(it, tuple):
            if it[1] < 1:
                raise ProtocolError(f'a repeat of {it[1]} times: N must be at least 1')
            for _ in range(it[1]):
                _expand(it[2], texts)
        else:
            texts.append(it.strip())


MAX_STEPS = 100_000


def parse_protocol(text: str) -> tuple[Step, ...]:
    """The protocol's steps, repeats expanded, numbered from 1; ProtocolError names what is wrong."""
    if not text or not text.strip():
        raise ProtocolError('the protocol has no steps')
    lines = []
    for line in text.replace('\r', '').split('\n'):  # "Repeat N times: a; b" is "[a; b] * N"
        m = re.match(r'\s*repeat\b(.*)', line, re.I)
        if m:
            m = re.fullmatch(r'\s*repeat\s+([0-9]+)\s+times?\s*:\s*(.+)', line, re.I)
            if not m:
                raise ProtocolError(f'{line.strip()!r}: write "Repeat N times: step; step" (on one '
                                    f'line) or "[step; step] * N"')
            line = f'[{m.group(2)}] * {m.group(1)}'
        lines.append(line)
    texts: list[str] = []
    _expand(_split('\n'.join(lines)), texts)
    if len(texts) > MAX_STEPS:
        raise ProtocolError(f'{len(texts)} steps after repeats: at most {MAX_STEPS}')
    steps = tuple(parse_step(t.strip(), k + 1) for k, t in enumerate(texts))
    if not steps:
        raise ProtocolError('the protocol has no steps')
    return steps


# -- what a bench can do ---------------------------------------------------------------------------
@dataclass(frozen=True)
class CellPack:
    """The test pack the protocol runs on: its cell's capacity, ratings and resistance."""

    cell: str
    capacity_ah: float           # per cell
    series: int
    parallel: int
    v_min: float                 # the cell's ratings (discharge_voltage_min_v, charge_voltage_max_v)
    v_max: float
    charge_max_a: float          # per cell
    discharge_max_a: float
    r_min_ohm: float             # per cell: the lowest one-period resistance over SOC (the CV gain)


@dataclass(frozen=True)
class BenchRange:
    """What the bench can put through the test pack (pack level, A): ``sink_a`` the load's
    discharge range, ``source_a`` what it can charge with (0: no supply)."""

    name: str
    sink_a: float
    source_a: float
    why_no_source: str = ''


def cell_pack(cell, series: int, parallel: int, period_s: float) -> CellPack:
    """The CellPack of ``series`` x ``parallel`` cells of ``cell`` (hail_sim.battery.CellParameters),
    its one-period resistance the lowest over SOC (the CV gain's R, the module docstring)."""
    from .battery import F_CTL, F_CTS, F_RS, F_RTL, F_RTS, soc_function
    p = cell.to_array()
    r_min = math.inf
    for k in range(2, 99):
        soc = k / 100.0
        r = soc_function(p, F_RS, soc)
        for fr, fc in ((F_RTS, F_CTS), (F_RTL, F_CTL)):
            rr = soc_function(p, fr, soc)
            tau = rr * soc_function(p, fc, soc)
            r += rr * (1.0 - math.exp(-period_s / tau)) if tau > 0 else 0.0
        r_min = min(r_min, r)
    rt = cell.ratings
    return CellPack(cell.name, cell.capacity_c / 3600.0, int(series), int(parallel),
                    rt.discharge_voltage_min_v, rt.charge_voltage_max_v, rt.charge_current_max_a,
                    rt.discharge_current_max_a, float(r_min))


def step_current_a(step: Step, pack: CellPack, v_cell: float | None = None) -> float:
    """A CC/CP step's cell current magnitude (A); a power step at voltage ``v_cell``
    (None: at the cell's lowest rated voltage, its largest current)."""
    q = step.value
    if q.unit == 'A':
        return q.value
    if q.unit == 'C':
        return q.value * pack.capacity_ah
    v = v_cell if v_cell else pack.v_min
    return q.value / v


def check_bench(steps: tuple[Step, ...], pack: CellPack, bench: BenchRange) -> list[str]:
    """What the bench or the cell cannot do, one line per step (empty: all can run)."""
    errors = []
    src_cell = bench.source_a / pack.parallel
    sink_cell = bench.sink_a / pack.parallel
    for s in steps:
        where = f'step {s.index} {s.text!r}'
        charges = s.kind == 'charge' or s.kind == 'hold'
        if charges and bench.source_a <= 0:
            errors.append(f'{where}: charging needs the supply: bench {bench.name} can source 0 A'
                          + (f' ({bench.why_no_source})' if bench.why_no_source else ''))
            continue
        if s.kind in ('charge', 'discharge'):
            i = step_current_a(s, pack)
            limit = src_cell if s.kind == 'charge' else sink_cell
            rated = pack.charge_max_a if s.kind == 'charge' else pack.discharge_max_a
            what = 'source' if s.kind == 'charge' else 'sink'
            if i > limit * (1 + 1e-9):
                can = bench.source_a if what == 'source' else bench.sink_a
                errors.append(f'{where}: {i:.4g} A a cell ({i * pack.parallel:.4g} A for the pack); bench '
                              f'{bench.name} can {what} {can:g} A ({limit:.4g} A a cell)')
            elif i > rated * (1 + 1e-9):
                errors.append(f'{where}: {i:.4g} A a cell exceeds cell {pack.cell}\'s rated {s.kind} current '
                              f'{rated:g} A')
            for u in s.until:
                if not pack.v_min <= u.value <= pack.v_max:
                    errors.append(f'{where}: until {u.value:g} V is outside cell {pack.cell}\'s rated '
                                  f'{pack.v_min:g}-{pack.v_max:g} V')
        if s.kind == 'hold':
            if not pack.v_min <= s.value.value <= pack.v_max:
                errors.append(f'{where}: {s.value.value:g} V is outside cell {pack.cell}\'s rated '
                              f'{pack.v_min:g}-{pack.v_max:g} V')
    return errors


# -- running it ----------------------------------------------------------------------------------
def cv_loop_gain(lag_periods: int) -> float:
    """g R of the CV hold for a reading ``lag_periods`` old: a quarter of the stability bound of
    ``e[k+1] = e[k] - K e[k-d]``, ``K < 2 sin(pi / (2 (2d + 1)))`` (d = 0: 2, the one-period loop;
    d = 7, the bridge's 15-sample median: 0.209), so the loop stays stable for a pack resistance
    up to 4x the one it was tuned on."""
    return 0.25 * 2.0 * math.sin(math.pi / (2 * (2 * lag_periods + 1)))


@dataclass
class StepRecord:
    index: int
    text: str
    start_s: float
    end_s: float = math.nan
    why: str = ''
    charge_c: float = 0.0      # pack, discharge positive
    energy_j: float = 0.0
    v_end: float = math.nan    # cell, as read (filtered)


@dataclass
class ProtocolRun:
    """Runs ``steps`` one I/O period at a time (pack level currents: discharge positive).

    ``start()`` gives the first period's pack current; ``on_period(v_pack, i_pack)`` takes the
    bench's reply to the last demand (the pack voltage and current it measured) and returns the
    next period's demand, or None once the last step has ended. ``records`` say how each step
    ended, with its charge and energy (from the measured current and voltage).

    ``lag_periods``: how old the voltage reading is, in periods. The bridge replies with its
    running median of the pack voltage (``median_window`` w of the bench file), which follows a
    monotone voltage (w - 1) / 2 periods late. So a voltage condition is judged on the reading
    extrapolated to the next period, ``v + (lag + 1) slope`` (the slope over the last w readings):
    a discharge to the cell's minimum ends before the raw voltage, which the supervisor and the
    bridge's limits judge, crosses it. A condition is not judged in a step's first 3 lag + 1 periods
    (the slope's readings still from the step before); its time always is. A hold regulates at its
    voltage, but at most ``CV_MARGIN_V`` below the cell's rated maximum (the supervisor's limit
    there): the lagged loop's settling after a CC charge overshoots by up to 0.5 mV for some 30
    periods at a 1 s period, which a limit at the rating would trip on. A charge to the rated
    maximum ends at that margin too: ended at the rating, the hold took over with the raw voltage
    0.02 mV under it on the pack model and over it on the emulated bench (the C/3 charge of
    `hail characterize`, the logger reading 4.2002 V a cell)."""

    steps: tuple[Step, ...]
    pack: CellPack
    bench: BenchRange
    period_s: float
    lag_periods: int = 0
    records: list[StepRecord] = field(default_factory=list)

    def __post_init__(self):
        errors = check_bench(self.steps, self.pack, self.bench)
        if errors:
            raise ProtocolError('\n'.join(errors))
        if self.lag_periods < 0:
            raise ProtocolError(f'lag_periods must be >= 0, got {self.lag_periods}')
        self.k = -1            # the step running
        self.t = 0.0           # protocol time at the start of the next period
        self.step_t = 0.0
        self.step_n = 0        # periods of the step answered
        self.i_cmd = 0.0       # pack current of the period in flight
        self.done = False
        r_pack = self.pack.r_min_ohm * self.pack.series / self.pack.parallel
        self.gain = cv_loop_gain(self.lag_periods) / r_pack
        self._v: list[float] = []  # the last readings (cell V), for the slope

    @property
    def step(self) -> Step | None:
        return self.steps[self.k] if 0 <= self.k < len(self.steps) else None

    def _begin(self, k: int) -> None:
        self.k, self.step_t, self.step_n = k, 0.0, 0
        if k < len(self.steps):
            self.records.append(StepRecord(k + 1, self.steps[k].text, self.t))

    def _cc(self, s: Step, v_cell: float | None) -> float:
        i = step_current_a(s, self.pack, v_cell) * self.pack.parallel
        return i if s.kind == 'discharge' else -i

    def _clamp(self, i: float) -> float:
        return min(max(i, -self.bench.source_a), self.bench.sink_a)

    def hold_target(self, s: Step) -> float:
        """The cell voltage hold step ``s`` regulates at."""
        return min(s.value.value, self.pack.v_max - CV_MARGIN_V)

    def _predicted(self) -> float:
        """The cell voltage the next period's reading would show unlagged."""
        v = self._v
        n = min(len(v) - 1, 2 * self.lag_periods + 1)
        slope = (v[-1] - v[-1 - n]) / n if n > 0 else 0.0
        return v[-1] + (self.lag_periods + 1) * slope

    def _ended(self, s: Step, v_cell: float, i_cell: float) -> str:
        if s.duration_s is not None and self.step_t >= s.duration_s - 1e-9:
            return f'{s.duration_s:g} s'
        if self.step_n <= 3 * self.lag_periods + 1:
            return ''  # the readings of the slope all from this step (the median's lag, its window)
        for u in s.until:
            if s.kind in ('discharge', 'charge'):
                v = self._predicted()
                if s.kind == 'discharge':
                    if v <= u.value:
                        return f'{v:.4f} V (read {v_cell:.4f} V) <= {u.value:g} V'
                    continue
                end = min(u.value, self.pack.v_max - CV_MARGIN_V)
                if v >= end:
                    why = f'{v:.4f} V (read {v_cell:.4f} V) >= {end:g} V'
                    if end != u.value:
                        why += f' (the rated {u.value:g} V less the {CV_MARGIN_V * 1e3:g} mV margin)'
                    return why
            elif abs(v_cell - self.hold_target(s)) <= CV_SETTLED_V:
                i_end = u.value * (self.pack.capacity_ah if u.unit == 'C' else 1.0)
                if abs(i_cell) <= i_end:
                    return f'|{i_cell:.4f}| A <= {i_end:.4g} A'
        return ''

    def _demand(self, s: Step, v_cell: float | None) -> float:
        if s.kind == 'rest':
            return 0.0
        if s.kind == 'hold':
            if v_cell is None:  # no reading yet: start from rest
                return 0.0
            err = v_cell - self.hold_target(s)
            return self._clamp(self.i_cmd + self.gain * err * self.pack.series)
        return self._clamp(self._cc(s, v_cell))

    def start(self) -> float:
        self._begin(0)
        self.i_cmd = self._demand(self.steps[0], None)
        return self.i_cmd

    def on_period(self, v_pack: float, i_pack: float) -> float | None:
        """The reply to the period in flight; the next period's pack current (None: done)."""
        if self.done:
            return None
        rec = self.records[-1]
        rec.charge_c += i_pack * self.period_s
        rec.energy_j += v_pack * i_pack * self.period_s
        self.t += self.period_s
        self.step_t += self.period_s
        self.step_n += 1
        v_cell, i_cell = v_pack / self.pack.series, i_pack / self.pack.parallel
        self._v.append(v_cell)
        del self._v[:-(2 * self.lag_periods + 2)]
        while True:
            why = self._ended(self.steps[self.k], v_cell, i_cell)
            if not why:
                break
            rec = self.records[-1]
            rec.end_s, rec.why, rec.v_end = self.t, why, v_cell
            if self.k + 1 >= len(self.steps):
                self.done = True
                self.i_cmd = 0.0
                return None
            # a hold starts from the present current: a CC charge hands over bumplessly
            self._begin(self.k + 1)
        self.i_cmd = self._demand(self.steps[self.k], v_cell)
        return self.i_cmd

    def summary(self) -> list[dict]:
        return [{'step': r.index, 'text': r.text, 'start_s': r.start_s, 'end_s': r.end_s, 'ended': r.why,
                 'charge_c': r.charge_c, 'charge_ah': r.charge_c / 3600.0, 'energy_wh': r.energy_j / 3600.0,
                 'v_end_cell': r.v_end} for r in self.records]


# -- in the sim's place on the loop -----------------------------------------------------------------
@dataclass
class _Clock:
    """What the sim node reads of a plant: time, SOC (unknown to a protocol), fidelity, step."""

    step_index: int = 0
    h: float = 1.0
    soc: float = math.nan
    fidelity: str = 'protocol'

    @property
    def t(self) -> float:
        return self.step_index * self.h


FINISH_PROTOCOL_ERROR = 5   # hail_sim.sim_loop.FINISH_ERROR: the node's failed exit


class ProtocolLoop:
    """The sim loop's lockstep interface (hail_sim.sim_loop.SimLoop: start, on_feedback,
    pending_demand, telemetry, energies, LI) over a :class:`ProtocolRun`, so the sim node and its
    lockstep driver run a protocol unchanged: the demand of period j is the schedule's pack
    current, the reply to it (the bench's voltage and current) decides period j+1. The run ends
    when the last step has (exit 0), or at ``n_periods``, the protocol's time bound, as an error."""

    def __init__(self, run: ProtocolRun, n_periods: int, capacity_c: float):
        import numpy as np

        from hail_msgs_py.units import exact_ns
        self.run = run
        self.h_ns = self.period_ns = exact_ns(run.period_s, 'protocol period')
        self.n_periods = int(n_periods)
        self.plant = _Clock(h=run.period_s)
        self.capacity_c = capacity_c
        self.LI = np.zeros(5, dtype=np.int64)   # pending stamp, duplicates, finished, started, -
        self.LI[0] = -1
        self.error = ''
        self.bridge_reason = ''
        self.v_fb = math.nan
        self.temp_c = math.nan
        self.hail_j = 0.0
        self.charge_c = 0.0
        self.i_cmd = 0.0

    @property
    def period(self) -> int:
        return self.plant.step_index

    @property
    def stamp_ns(self) -> int:
        return self.period * self.period_ns

    @property
    def finished(self) -> int:
        return int(self.LI[2])

    @property
    def finish_text(self) -> str:
        if not self.finished:
            return 'running'
        if self.error:
            return f'simulation error: {self.error}'
        if self.bridge_reason:
            return f'bridge reported a trip: {self.bridge_reason}'
        if self.finished == 3:
            return 'stopped on request'
        n = len(self.run.records)
        return f'protocol complete: {n} step{"s" if n != 1 else ""} in {self.run.t:g} s'

    def request_stop(self) -> None:
        if not self.finished:
            self.LI[2] = 3

    def energies(self) -> dict:
        return {'battery_j': self.hail_j, 'hail_j': self.hail_j, 'twin_j': math.nan,
                'charge_c': self.charge_c}

    def state_arrays(self):
        raise RuntimeError('a protocol run takes no snapshots')

    def restore_arrays(self, arrays) -> None:
        raise RuntimeError('a protocol run does not resume from a snapshot')

    def _demand(self):
        from hail_msgs_py import records as r
        if self.finished:
            self.LI[0] = -1
            return None
        stamp = (self.period - 1) * self.period_ns
        self.LI[0] = stamp
        return r.PackCurrentDemand(stamp, float(self.i_cmd), float(self.v_fb))

    def start(self):
        if self.LI[3]:
            return self._demand() if self.LI[0] >= 0 else None
        self.LI[3] = 1
        self.i_cmd = self.run.start()
        self.plant.step_index = 1
        return self._demand()

    def pending_demand(self):
        return self._demand() if self.LI[0] >= 0 and not self.finished else None

    def on_feedback(self, fb):
        """The reply to the pending demand; the next demand (None: finished, or a duplicate)."""
        from hail_msgs_py import records as r

        from .sim_loop import LoopProtocolError
        pending = int(self.LI[0])
        if pending < 0:
            raise LoopProtocolError(f'reply for {fb.stamp_ns} ns but no demand is pending')
        if fb.stamp_ns < pending:
            self.LI[1] += 1
            return None
        if fb.stamp_ns > pending:
            raise LoopProtocolError(f'reply for {fb.stamp_ns} ns, ahead of the pending demand {pending} ns')
        if fb.health != r.PackHealth.GOOD or not fb.load_on:
            self.bridge_reason = f'{fb.health.name}, load {"on" if fb.load_on else "off"}'
            self.LI[2] = 4
            self.LI[0] = -1
            return None
        if not (math.isfinite(fb.voltage_v) and fb.voltage_v > 0 and math.isfinite(fb.current_a)):
            raise LoopProtocolError(f'reply for {fb.stamp_ns} ns carries pack voltage {fb.voltage_v}, '
                                    f'current {fb.current_a}')
        self.v_fb, self.temp_c = fb.voltage_v, fb.temperature_c
        T = self.run.period_s
        self.hail_j += fb.voltage_v * fb.current_a * T
        self.charge_c += fb.current_a * T
        i = self.run.on_period(fb.voltage_v, fb.current_a)
        if i is None:
            self.LI[2] = 1
            self.LI[0] = -1
            return None
        if self.period >= self.n_periods:
            self.error = (f'the protocol ran past its time bound ({self.n_periods * T:g} s) in step '
                          f'{self.run.k + 1} {self.run.step.text!r}')
            self.LI[2] = FINISH_PROTOCOL_ERROR
            self.LI[0] = -1
            return None
        self.i_cmd = i
        self.plant.step_index += 1
        return self._demand()

    def telemetry(self):
        """The sim pack's state as the protocol knows it: the bench's last reading and the current
        it demands (its SOC is not known: NaN, which no SOC limit judges), and a still drive."""
        from hail_msgs_py import records as r
        stamp = self.stamp_ns
        sim, twin = (r.PackState(stamp, src, self.v_fb, self.i_cmd, math.nan, math.nan, self.capacity_c,
                                 self.temp_c) for src in ('sim', 'twin'))
        return sim, twin, r.DriveState(stamp, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def duration_bound_s(steps: tuple[Step, ...], pack: CellPack) -> float:
    """An upper bound of the protocol's length (its time bound: the manifest's duration): a step's
    time where it has one, else a CC step's full capacity at its current x 1.5, a hold 4 h."""
    total = 0.0
    for s in steps:
        if s.duration_s is not None:
            total += s.duration_s
        elif s.kind == 'hold':
            total += 4 * 3600.0
        else:
            total += 1.5 * pack.capacity_ah / step_current_a(s, pack) * 3600.0
    return total


def protocol_hash(text: str, period_s: float, bench: str) -> str:
    """The run manifest's config hash of a protocol run (its trial.config_hash)."""
    import hashlib
    return hashlib.sha256(f'{text}\0{period_s!r}\0{bench}'.encode()).hexdigest()
