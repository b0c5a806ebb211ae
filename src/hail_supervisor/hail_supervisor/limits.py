"""Limit checks of a trial, without ROS: SOC window, test-pack cell voltage, temperature, bridge
trips, stale data and lost nodes, and the independent logger against the loop's readings. Each
check yields events with a configured action.

Faults latch: a limit that fired does not fire again (one event, one action). Voltage and
temperature faults are debounced over `debounce_samples` consecutive raw (unfiltered) samples, so a
single ADC spike cannot stop a 12 h trial but a real excursion stops it within a few samples.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

from hail_msgs_py import records as r
from hail_msgs_py.limits import Action, LimitsConfig

__all__ = ['Action', 'LimitsConfig', 'LimitEvent', 'LimitMonitor', 'limits_of']


def limits_of(manifest) -> LimitsConfig:
    """The LimitsConfig of a run manifest (its values are SI numbers, as resolved)."""
    return LimitsConfig.model_validate({**manifest.limit_values(), 'actions': manifest.actions},
                                       context={'si': True})


@dataclass(frozen=True)
class LimitEvent:
    kind: str  # soc, soc_start, cell_voltage, temperature, temperature_warn, bridge_trip, bridge_lifecycle,
    # stale_*, lost_*
    level: r.Level
    action: Action
    message: str
    values: tuple[tuple[str, str], ...] = ()

    def to_status(self) -> r.StatusEntry:
        return r.StatusEntry(self.level, f'limit.{self.kind}', self.message, 'hail_supervisor',
                             self.values + (('action', self.action.value),))


@dataclass
class _Debounce:
    n: int
    count: int = 0

    def hit(self, over: bool) -> bool:
        self.count = self.count + 1 if over else 0
        return self.count >= self.n


class _LoopRanges:
    """The loop's test-pack readings on sim time (their stamps) as ranges per 0.1 s, for the
    independent logger's comparison: bounded memory whatever the loop's rate, any window (to
    0.1 s) within the last ``keep_s``. A logger sample stamped t is compared with the loop's
    readings stamped within ``window`` of t, once the loop's readings have reached t: never by
    receipt time, since lockstep runs sim time many times faster than the wall clock and the
    logger's samples arrive in bursts (the bridge reads it every 2 s of wall time)."""

    BUCKET_S = 0.1

    def __init__(self, keep_s: float):
        self.keep_s = keep_s
        # bucket index -> [V lo, V hi, A lo, A hi, degC lo, degC hi] (NaN-free: inf when none)
        self.buckets: dict[int, list[float]] = {}
        self.newest_s = -math.inf

    def add(self, t_s: float, values: tuple[float, float, float]) -> None:
        if t_s < self.newest_s:  # sim time went back (a restart from a snapshot): start again
            self.buckets.clear()
        self.newest_s = t_s
        b = self.buckets.setdefault(math.floor(t_s / self.BUCKET_S),
                                    [math.inf, -math.inf, math.inf, -math.inf, math.inf, -math.inf])
        for k, x in enumerate(values):
            if math.isfinite(x):
                b[2 * k], b[2 * k + 1] = min(b[2 * k], x), max(b[2 * k + 1], x)
        oldest = math.floor((t_s - self.keep_s) / self.BUCKET_S)
        if len(self.buckets) > self.keep_s / self.BUCKET_S + 2:
            for key in [k for k in self.buckets if k < oldest]:
                del self.buckets[key]

    def ranges(self, t_s: float, window_s: float) -> list[tuple[float, float] | None]:
        """(lo, hi) of V, A and degC over the readings stamped within ``window_s`` of ``t_s`` (None
        for a quantity with none)."""
        lo_b = math.floor((t_s - window_s) / self.BUCKET_S)
        hi_b = math.floor((t_s + window_s) / self.BUCKET_S)
        acc = [math.inf, -math.inf, math.inf, -math.inf, math.inf, -math.inf]
        for key, b in self.buckets.items():
            if lo_b <= key <= hi_b:
                for k in range(3):
                    acc[2 * k], acc[2 * k + 1] = min(acc[2 * k], b[2 * k]), max(acc[2 * k + 1], b[2 * k + 1])
        return [(acc[2 * k], acc[2 * k + 1]) if acc[2 * k] <= acc[2 * k + 1] else None for k in range(3)]


# How far behind the loop (sim time) a logger sample may arrive and still be compared: the bridge
# reads the logger every 2 s of wall time, at most 100 samples (200 s of sim time at 2 s) a read
LOGGER_LAG_S = 600.0
# logger samples ahead of the loop waiting for its readings: a silent loop is check_silence's
# business, so only the latest are kept
LOGGER_PENDING_MAX = 200


@dataclass
class LimitMonitor:
    cfg: LimitsConfig
    test_series: int = 0  # cells in series in the test pack (the run manifest's); 0: no test pack
    watched: tuple[str, ...] = ('sim', 'bridge')  # sources whose silence matters
    # False: the trial takes its start from the test pack (initial_soc_from: test_pack_ocv), so no
    # start SOC is expected of it
    check_soc_start: bool = True
    latched: set[str] = field(default_factory=set)
    last_seen: dict[str, float] = field(default_factory=dict)
    started: dict[str, bool] = field(default_factory=dict)

    def __post_init__(self):
        self._v_low = _Debounce(self.cfg.debounce_samples)
        self._v_high = _Debounce(self.cfg.debounce_samples)
        self._t_high = _Debounce(self.cfg.debounce_samples)
        self._t_warned = False
        self._soc_checked = not self.check_soc_start
        self._bridge_held_at: float | None = None
        # the loop's test-pack readings (on their sim-time stamps) the logger is compared with,
        # and the logger's samples stamped past the loop's newest reading, waiting for it
        self._loop = _LoopRanges(max(LOGGER_LAG_S, 2.0 * self.cfg.logger_window))
        self._logger_waiting: deque[r.PackState] = deque(maxlen=LOGGER_PENDING_MAX)
        self._loop_temperature = math.nan
        self._logger_v_low = _Debounce(self.cfg.logger_debounce_samples)
        self._logger_v_high = _Debounce(self.cfg.logger_debounce_samples)
        self._logger_t_high = _Debounce(self.cfg.logger_debounce_samples)
        self._logger_mismatch = {q: _Debounce(self.cfg.logger_debounce_samples)
                                 for q in ('voltage', 'current', 'temperature')}

    def fire(self, kind: str, level: r.Level, action: Action, message: str, **values) -> list[LimitEvent]:
        """The event of limit ``kind``, once (it latches); [] if it fired already."""
        if kind in self.latched:
            return []
        self.latched.add(kind)
        vals = tuple((k, f'{v:.6g}' if isinstance(v, float) else str(v)) for k, v in values.items())
        return [LimitEvent(kind, level, action, message, vals)]

    def _fault_level(self, action: Action) -> r.Level:
        return r.Level.OK if action == Action.END_TRIAL else (
            r.Level.WARN if action == Action.WARN else r.Level.ERROR)

    def heartbeat(self, source: str, now: float) -> list[LimitEvent]:
        self.last_seen[source] = now
        self.started[source] = True
        ev = []
        if f'stale_{source}' in self.latched and f'lost_{source}' not in self.latched:
            self.latched.discard(f'stale_{source}')  # fresh again: re-arm the warning
        return ev

    def on_sim_pack(self, s: r.PackState, now: float) -> list[LimitEvent]:
        ev = self.heartbeat('sim', now)
        c = self.cfg
        if not self._soc_checked:
            self._soc_checked = True
            if abs(s.soc - c.soc_start) > c.soc_start_tolerance:
                ev += self.fire('soc_start', r.Level.WARN, Action.WARN,
                                 f'trial starts at SOC {s.soc:.4f}, not {c.soc_start:g} '
                                 f'(+/-{c.soc_start_tolerance:g})', soc=s.soc, expected=c.soc_start)
        if s.soc <= c.soc_stop:
            a = c.actions.soc
            ev += self.fire('soc', self._fault_level(a), a,
                             f'SOC {s.soc:.4f} reached the stop at {c.soc_stop:g}',
                             soc=s.soc, limit=c.soc_stop)
        return ev

    def on_test_pack(self, s: r.PackState, now: float) -> list[LimitEvent]:
        ev = self.heartbeat('bridge', now)
        c = self.cfg
        temp = s.temperature_c if math.isfinite(s.temperature_c) else self._loop_temperature
        t_s = s.stamp_ns * 1e-9
        if t_s < self._loop.newest_s:  # a restart from a snapshot: the waiting samples are past
            self._logger_waiting.clear()
        self._loop.add(t_s, (s.voltage_v, s.current_a, temp))
        while self._logger_waiting and self._logger_waiting[0].stamp_ns * 1e-9 <= t_s:
            ev += self._compare_logger(self._logger_waiting.popleft())
        if s.cell_voltages_v:
            lo, hi = min(s.cell_voltages_v), max(s.cell_voltages_v)
        else:
            if self.test_series < 1:  # never a crash in a limit check: a fault, named
                a = c.actions.cell_voltage
                return ev + self.fire('cell_voltage', self._fault_level(a), a,
                                       'a test-pack state arrived but the run has no test pack')
            lo = hi = s.voltage_v / self.test_series
        if not math.isfinite(lo):
            return ev
        a = c.actions.cell_voltage
        if self._v_low.hit(lo < c.cell_voltage_min):
            ev += self.fire('cell_voltage', self._fault_level(a), a,
                             f'test-pack cell voltage {lo:.3f} V below {c.cell_voltage_min:g} V '
                             f'for {c.debounce_samples} samples', cell_voltage=lo, limit=c.cell_voltage_min)
        if self._v_high.hit(hi > c.cell_voltage_max):
            ev += self.fire('cell_voltage', self._fault_level(a), a,
                             f'test-pack cell voltage {hi:.3f} V above {c.cell_voltage_max:g} V '
                             f'for {c.debounce_samples} samples', cell_voltage=hi, limit=c.cell_voltage_max)
        return ev

    def on_temperature(self, t: r.TemperatureReading, now: float) -> list[LimitEvent]:
        ev = self.heartbeat('bridge', now)
        c = self.cfg
        self._loop_temperature = t.temperature_c
        if t.temperature_c > c.temperature_warn and not self._t_warned:
            self._t_warned = True
            ev.append(LimitEvent('temperature_warn', r.Level.WARN, Action.WARN,
                                 f'test pack at {t.temperature_c:.1f} C, above the warning level '
                                 f'{c.temperature_warn:g} C', (('temperature_c', f'{t.temperature_c:.3f}'),)))
        elif t.temperature_c < c.temperature_warn - 1.0:
            self._t_warned = False
        a = c.actions.temperature
        if self._t_high.hit(t.temperature_c > c.temperature_max):
            ev += self.fire('temperature', self._fault_level(a), a,
                             f'test pack at {t.temperature_c:.1f} C, above {c.temperature_max:g} C',
                             temperature_c=t.temperature_c, limit=c.temperature_max)
        return ev

    def on_logger(self, s: r.PackState, now: float) -> list[LimitEvent]:
        """One sample of the independent logger: the cell-voltage and temperature limits on its own
        readings (a blinded loop does not blind these), and its agreement with the loop's readings
        stamped within `logger_window` of its own stamp (sim time both), as soon as the loop's
        readings have reached its stamp. Not a heartbeat: the logger is not the loop."""
        c = self.cfg
        ev: list[LimitEvent] = []
        if self.test_series >= 1 and math.isfinite(s.voltage_v):
            cell = s.voltage_v / self.test_series
            a = c.actions.cell_voltage
            for deb, over, bound, word in (
                    (self._logger_v_low, cell < c.cell_voltage_min, c.cell_voltage_min, 'below'),
                    (self._logger_v_high, cell > c.cell_voltage_max, c.cell_voltage_max, 'above')):
                if deb.hit(over):
                    ev += self.fire('logger_cell_voltage', self._fault_level(a), a,
                                     f'the independent logger reads {cell:.3f} V a cell '
                                     f'({s.voltage_v:.3f} V), {word} {bound:g} V for {deb.n} samples',
                                     cell_voltage=cell, limit=bound)
        if math.isfinite(s.temperature_c):
            a = c.actions.temperature
            if self._logger_t_high.hit(s.temperature_c > c.temperature_max):
                ev += self.fire('logger_temperature', self._fault_level(a), a,
                                 f'the independent logger reads {s.temperature_c:.1f} C, above '
                                 f'{c.temperature_max:g} C for {self._logger_t_high.n} samples',
                                 temperature_c=s.temperature_c, limit=c.temperature_max)
        if s.stamp_ns * 1e-9 > self._loop.newest_s:  # the loop has not reached it yet
            self._logger_waiting.append(s)
            return ev
        return ev + self._compare_logger(s)

    def _compare_logger(self, s: r.PackState) -> list[LimitEvent]:
        c = self.cfg
        ev: list[LimitEvent] = []
        series = max(self.test_series, 1)
        ranges = self._loop.ranges(s.stamp_ns * 1e-9, c.logger_window)
        for rng, (qty, logged, tol, unit) in zip(ranges, (
                ('voltage', s.voltage_v, c.logger_voltage_tolerance * series, 'V'),
                ('current', s.current_a, c.logger_current_tolerance, 'A'),
                ('temperature', s.temperature_c, c.logger_temperature_tolerance, 'C')), strict=True):
            # no loop reading near its stamp (a silent loop is check_silence's business, a sample
            # over LOGGER_LAG_S behind the loop has nothing left to be compared with)
            if not math.isfinite(logged) or rng is None:
                continue
            lo, hi = rng
            off = max(lo - logged, logged - hi, 0.0)
            if self._logger_mismatch[qty].hit(off > tol):
                a = c.actions.logger_mismatch
                ev += self.fire('logger_mismatch', self._fault_level(a), a,
                                 f'the independent logger and the loop disagree on the test-pack {qty}: '
                                 f'logger {logged:.3f} {unit}, loop {lo:.3f}..{hi:.3f} {unit} stamped within '
                                 f'{c.logger_window:g} s of its sample at '
                                 f'{s.stamp_ns * 1e-9:.3f} s (tolerance {tol:g} {unit}) for '
                                 f'{c.logger_debounce_samples} samples',
                                 quantity=qty, logger=logged, loop_min=lo, loop_max=hi, tolerance=tol)
        return ev

    def on_feedback(self, fb: r.PackFeedback, now: float) -> list[LimitEvent]:
        ev = self.heartbeat('bridge', now)
        if fb.health != r.PackHealth.GOOD or not fb.load_on:
            a = self.cfg.actions.bridge_trip
            ev += self.fire('bridge_trip', self._fault_level(a), a,
                             f'the bridge reports {fb.health.name} with the load '
                             f'{"not confirmed off" if fb.load_on else "off"}', health=fb.health.name)
        return ev

    def on_bridge_transition(self, transition: str, start: str, goal: str, asked: bool) -> list[LimitEvent]:
        """A lifecycle transition of the bridge (its transition_event). One that leaves `active`
        and was not asked for by the shutdown sequence (`asked`) means the bench is no longer
        driven by the trial (error processing, a shutdown or deactivate by someone else): a safe
        stop, whatever the actions say (no other action can carry the trial on)."""
        if start != 'active' or asked:
            return []
        return self.fire('bridge_lifecycle', r.Level.ERROR, Action.SAFE_STOP,
                          f'the bridge left active unasked: {transition} ({start} -> {goal})',
                          transition=transition, start=start, goal=goal)

    def check_silence(self, now: float) -> list[LimitEvent]:
        """Stale and lost sources (only once a source has been heard from)."""
        ev = []
        c = self.cfg
        # the bridge's loop topics answer the sim's demands: while the sim itself is silent (lost,
        # restarting, not heard again yet) the bridge is not lost (a warning at most), and its
        # silence counts again from the last check before the sim was back
        sim_running = 'sim' not in self.watched or bool(
            self.started.get('sim') and now - self.last_seen['sim'] <= c.stale_after)
        for src in self.watched:
            if not self.started.get(src):
                continue
            held = src == 'bridge' and not sim_running
            if src == 'bridge':
                if held:
                    self._bridge_held_at = now
                elif self._bridge_held_at is not None:
                    self.last_seen[src] = max(self.last_seen[src], self._bridge_held_at)
                    self._bridge_held_at = None
            quiet = now - self.last_seen[src]
            if quiet > c.lost_after and not held:
                a = c.actions.lost_sim if src == 'sim' else c.actions.lost_bridge
                ev += self.fire(f'lost_{src}', self._fault_level(a), a,
                                 f'no data from the {src} for {quiet:.1f} s (lost after {c.lost_after:g} s)',
                                 silent_s=quiet)
            elif quiet > c.stale_after:
                ev += self.fire(f'stale_{src}', r.Level.WARN, c.actions.stale,
                                 f'no data from the {src} for {quiet:.1f} s', silent_s=quiet)
        return ev

    def rearm(self, kind: str) -> None:
        """After a restart: a lost source may be lost again."""
        self.latched.discard(kind)
        src = kind.removeprefix('lost_')
        self.started[src] = False
