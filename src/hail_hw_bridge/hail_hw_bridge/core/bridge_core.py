"""BridgeCore: one I/O period of the hardware bridge, composed of the safety chain and the
instrument session, and the owner of the bridge's lifecycle state.

Plain Python (no rclpy); the lifecycle node is a thin adapter. Per demand:

    sim pack current --eq 2.1--> test-pack current --clamp/slew--> + supply --> load command
    --quantise--> write / read (one round trip) --> median filter --eq 2.2--> sim pack volts

:class:`~.safety.SafetyChain` decides (the demand's range and stamp; thermal trip, LM35 at 45 C;
the temperature sensor's plausibility; physically possible voltage and two-tier voltage limits;
readback plausibility and stuck readings; the command watchdog), :class:`~.session.InstrumentSession`
talks to the instruments. Any trip or instrument error drives every instrument to the safe state
(supply output off, then load current 0 and input off) and is latched with a reason. The safe
state is what the instruments read back (:class:`~.session.SafeStateReport`): one that is not
confirmed (a lost link that did not come back within ``reconnect_s``) stays pending and is
retried (:meth:`BridgeCore.retry_safe_state`) until it is.

Currents here are positive when discharging (as :mod:`hail_msgs_py.records`).
"""

from __future__ import annotations

import math
import statistics
import threading
import time
from dataclasses import dataclass

from hail_msgs_py import contract

from ..errors import InstrumentError
from .authority import DemandAuthority
from .lifecycle import TRANSITIONS, BridgeState
from .safety import (DEAD, GOOD, HEALTH_NAMES, OVERHEAT, OVERVOLTAGE, TEMP_MEDIAN_WINDOW,
                     UNSPEC_FAILURE, WATCHDOG, SafetyChain, Trip)
from .scaling import PackScaling
from .session import InstrumentSession, Instruments, SafeStateReport
from .settings import LOCKSTEP_WATCHDOG_S, CoreSettings

__all__ = ['DEAD', 'GOOD', 'HEALTH_NAMES', 'LOCKSTEP_WATCHDOG_S', 'OVERHEAT', 'OVERVOLTAGE',
           'TEMP_MEDIAN_WINDOW', 'UNSPEC_FAILURE', 'WATCHDOG', 'BridgeCore', 'BridgeSample',
           'BridgeState', 'CoreSettings', 'InstrumentSession', 'Instruments', 'SafeStateReport',
           'SafetyChain', 'Trip']


# the /diagnostics status of the bridge's safe state (contract.BRIDGE_NODE + ': safe state')
SAFE_STATE_STATUS = 'hail_bridge: safe state'


@dataclass(frozen=True, slots=True)
class BridgeSample:
    stamp_ns: int
    demand_a: float          # sim pack, + discharge
    test_cmd_a: float        # clamped test-pack current
    load_cmd_a: float        # what went to the load
    v_raw: float             # test pack, unfiltered
    i_load: float            # load current readback (NaN if the load does not measure it)
    i_test: float            # test-pack current estimate (load - supply)
    v_filt: float            # test pack, median filtered
    v_sim: float             # filtered, scaled to the sim pack (eq. 2.2)
    i_sim: float             # i_test scaled to the sim pack
    temperature_c: float
    health: int
    load_on: bool


class BridgeCore:
    def __init__(self, settings: CoreSettings, scaling: PackScaling, inst: Instruments, *,
                 clock_ns=time.monotonic_ns):
        self.s = settings
        self.scaling = scaling
        self.inst = inst
        self.clock_ns = clock_ns
        self.lock = threading.RLock()
        self._state = BridgeState.UNCONFIGURED
        self.trip: Trip | None = None
        self.events: list[str] = []
        self.period_ns = int(round(settings.io_period_s * 1e9))
        self.session = InstrumentSession(inst, settings)
        self.chain = self._new_chain()
        self.last: BridgeSample | None = None
        self._last_stamp: int | None = None
        self.authority = DemandAuthority()   # whose demands are obeyed (the node feeds it)
        self.safe: SafeStateReport | None = None   # the last safe state's outcome
        self._safe_sequence = 0
        self.logger_fault = ''                     # the independent logger's last error
        self.logger_faults = 0
        # realtime: sim time 0 on clock_ns (the earliest a demand arrived for its stamp; the first
        # demand's only until a later one: a re-sent first demand arrives late for its stamp),
        # and the logger's clock minus clock_ns, to put the logger's samples on sim time
        self.sim_zero_ns: int | None = None
        self._sim_zero_first: int | None = None
        self.logger_offset_s: float | None = None
        self.logger_dropped = 0                    # samples from before sim time 0
        self.open_circuit_v = math.nan             # the test pack at activation (0 A): session.activate

    def _new_chain(self) -> SafetyChain:
        return SafetyChain(self.s, self.session.supply_setting_a, self.period_ns)

    # ------------------------------------------------------------------ the state (its owner)
    @property
    def state(self) -> BridgeState:
        return self._state

    def _enter(self, state: BridgeState) -> None:
        if state not in TRANSITIONS[self._state]:
            raise RuntimeError(f'bridge state {self._state} cannot become {state}')
        self._state = state

    # the parts, by their old names (the node, the tests and diagnostics read them)
    watchdog = property(lambda self: self.chain.watchdog)
    command = property(lambda self: self.chain.command)
    median = property(lambda self: self.chain.median)
    thermal = property(lambda self: self.chain.thermal)
    vlimits = property(lambda self: self.chain.vlimits)
    plaus = property(lambda self: self.chain.plaus)
    temperature_c = property(lambda self: self.chain.temperature_c)
    idn = property(lambda self: self.session.idn)
    readback = property(lambda self: self.session.readback)
    unavailable = property(lambda self: self.session.unavailable)
    supply_current_a = property(lambda self: self.session.supply_current_a)
    n_steps = property(lambda self: self.session.n_steps)
    n_errors = property(lambda self: self.session.n_errors)
    logger_count = property(lambda self: self.session.logger_count)
    has_temperature = property(lambda self: self.session.has_temperature)

    # ------------------------------------------------------------------ lifecycle
    def configure(self) -> None:
        """Open/identify the instruments, drive them to zero, write and read back the limits."""
        with self.lock:
            if BridgeState.INACTIVE not in TRANSITIONS[self._state]:
                raise RuntimeError(f'configure from state {self._state.value!r}')
            self.trip = None
            self.chain = self._new_chain()
            try:
                self.session.configure()
                t = 25.0
                for _ in range(TEMP_MEDIAN_WINDOW if self.session.has_temperature else 0):
                    t = self.chain.temperature(self.session.read_temperature(force=True))
                self.chain.check_start_temperature(t)
            except InstrumentError as exc:
                safe = self.safe_state()
                self._enter(BridgeState.UNCONFIGURED)
                self._event(f'configure failed: {exc}; {safe.message}')
                raise
            self._enter(BridgeState.INACTIVE)
            self._event('configured: ' + ', '.join(f'{k}={v!r}' for k, v in self.idn.items()))

    def activate(self) -> None:
        with self.lock:
            if self._state != BridgeState.INACTIVE:
                raise RuntimeError(f'activate from state {self._state.value!r}')
            try:
                # test-pack current 0: the load takes exactly what the supply will give
                at_zero = self.session.activate(self.chain.command.load_command(0.0))
            except InstrumentError as exc:
                safe = self.safe_state()
                self._event(f'activate failed: {exc}; {safe.message}')
                raise
            self.chain.arm(self.clock_ns())
            # the voltage filter starts from the pack at rest, as it was before the first demand:
            # with fewer samples than its window a median is their mean at two, and a spike at
            # the second reading went into the sim's first periods (the seed bench: 4.19 V a cell)
            for v in at_zero:
                self.chain.median.update(v)
            measured = [v for v in at_zero if not math.isnan(v)]
            self.open_circuit_v = statistics.median(measured) if measured else math.nan
            self._last_stamp = None
            self.safe = None        # the load is on: no safe state to report or retry
            self._enter(BridgeState.ACTIVE)
            self._event('active: load input on')

    def deactivate(self) -> list[str]:
        """Safe state and inactive; returns the safe state's problems (:attr:`safe` has it all)."""
        with self.lock:
            safe = self.safe_state()
            if self._state == BridgeState.ACTIVE:
                self._enter(BridgeState.INACTIVE)
            self._event(f'deactivated: {safe.message}')
            return safe.problems

    def abandon_activation(self) -> list[str]:
        """Back to inactive with the instruments safe (e.g. a restore that failed)."""
        with self.lock:
            safe = self.safe_state()
            if self._state == BridgeState.ACTIVE:
                self._enter(BridgeState.INACTIVE)
            return safe.problems

    def shutdown(self) -> list[str]:
        with self.lock:
            safe = self.safe_state()
            self._enter(BridgeState.FINALIZED)
            self.session.close()
            self._event(f'shut down: {safe.message}')
            return safe.problems

    def safe_state(self) -> SafeStateReport:
        """Supply off, then load current 0 and input off, each confirmed by read-back; a lost
        link is reconnected for ``reconnect_s``. Never raises."""
        with self.lock:
            return self._record_safe(self.session.safe_state())

    def _record_safe(self, report: SafeStateReport) -> SafeStateReport:
        self._safe_sequence += 1
        report.sequence = self._safe_sequence
        self.safe = report
        return report

    @property
    def safe_pending(self) -> bool:
        """A safe state was asked for and not confirmed (it is retried)."""
        return self.safe is not None and not self.safe.confirmed

    def retry_safe_state(self) -> SafeStateReport | None:
        """One more try (reconnect, then the sequence once) at a safe state that was not
        confirmed; None when there is none pending (or the session is closed)."""
        with self.lock:
            if not self.safe_pending or self._state == BridgeState.FINALIZED:
                return None
            retries = self.safe.retries + 1
            report = self.session.safe_state(window_s=0.0, reconnect_first=True)
            report.retries = retries
            self._record_safe(report)
            if report.confirmed:
                self._event(f'safe state retry {retries}: {report.message}')
            return report

    # ------------------------------------------------------------------ the loop
    def _event(self, text: str) -> None:
        self.events.append(text)
        if len(self.events) > 1000:
            del self.events[:100]

    @property
    def load_maybe_on(self) -> bool:
        """What a reply says of the load once it is not driven: off only when the last safe
        state was confirmed by read-back (a lost link leaves it as it was: maybe on)."""
        return self.safe is not None and not self.safe.confirmed

    def _trip(self, health: int, reason: str) -> Trip:
        safe = self.safe_state()
        self.trip = Trip(health, reason, self.clock_ns(), safe.problems)
        self._enter(BridgeState.TRIPPED)
        self._event(f'TRIP {self.trip.name}: {reason}; {safe.message}')
        return self.trip

    def _idle(self, stamp_ns: int, demand_a: float) -> BridgeSample:
        health = self.trip.health if self.trip else GOOD
        v = self.last.v_filt if self.last else math.nan
        return BridgeSample(stamp_ns, demand_a, 0.0, 0.0, math.nan, math.nan, 0.0, v,
                            self.scaling.sim_voltage(v), 0.0, self.temperature_c, health,
                            self.load_maybe_on)

    def step(self, stamp_ns: int, demand_a: float) -> BridgeSample:
        """Answer one demand (sim pack current, + discharge) for the period starting at stamp:
        the chain's command, the session's write and read, the chain's verdict."""
        now = self.clock_ns()
        with self.lock:
            cmd = self._command(stamp_ns, demand_a, now)
            if cmd is None:
                return self._idle(stamp_ns, demand_a)
            test_a, load_a = cmd
            try:
                self.session.write(stamp_ns, load_a)
                m, raw_t = self.session.read()
                self._sample_supply(stamp_ns)
            except InstrumentError as exc:
                return self._io_failed(stamp_ns, demand_a, exc)
            return self._judge(stamp_ns, demand_a, test_a, load_a, m, raw_t)

    @property
    def plays_blocks(self) -> bool:
        """The load takes a block of set points as one buffered, hardware-timed output."""
        return self.session.plays_blocks

    def step_block(self, demands: list[tuple[int, float]], dt_s: float) -> list[BridgeSample]:
        """Block-streamed realtime on a buffered load (#15 point 6): every demand judged and
        commanded as :meth:`step` does (a verdict trips before any of the block reaches the
        load), the block's set points out as one buffered output played every ``dt_s`` with one
        reading a sample, then every reading judged in order as :meth:`step` judges it. A trip
        on sample k goes to the safe state at once; the buffer's later samples (already played,
        each within the checked command limits) are answered as after any trip."""
        now = self.clock_ns()
        with self.lock:
            cmds = []
            for stamp_ns, demand_a in demands:
                cmd = self._command(stamp_ns, demand_a, now)
                if cmd is None:
                    return [self._idle(st, d) for st, d in demands]
                cmds.append(cmd)
            try:
                readings = self.session.play_block([load_a for _, load_a in cmds], dt_s)
                self._sample_supply(demands[-1][0])
            except InstrumentError as exc:
                return [self._io_failed(st, d, exc) for st, d in demands]
            out = []
            for (stamp_ns, demand_a), (test_a, load_a), (m, raw_t) in zip(demands, cmds, readings,
                                                                          strict=True):
                if self._state != BridgeState.ACTIVE:
                    out.append(self._idle(stamp_ns, demand_a))
                else:
                    out.append(self._judge(stamp_ns, demand_a, test_a, load_a, m, raw_t))
            return out

    def _sample_supply(self, stamp_ns: int) -> None:
        """The supply's measured current (every 0.5 s of sim time) becomes the command path's
        offset: the load takes the pack's share on top of what the supply really gives, so a
        rest is a rest and a charge the charge asked for when the supply droops in CV (at the
        top of a charge it gives less than its CC setting)."""
        self.session.sample_supply(stamp_ns)
        self.chain.command.supply_offset_a = self.session.supply_current_a

    def _command(self, stamp_ns: int, demand_a: float, now: int) -> tuple[float, float] | None:
        """The checks before any I/O and the command (test-pack current, load command); None:
        not active, or tripped here."""
        chain = self.chain
        chain.feed(now)
        if self._state != BridgeState.ACTIVE:
            return None
        test_demand_a = self.scaling.test_current(demand_a)
        verdict = chain.demand_verdict(stamp_ns, self._last_stamp, demand_a, test_demand_a)
        if verdict is not None:           # judged before any I/O: the bench never sees it
            self._trip(*verdict)
            return None
        if not self.s.lockstep:
            zero = now - stamp_ns
            if stamp_ns == 0 and self._sim_zero_first is None:
                self._sim_zero_first = zero
            elif stamp_ns > 0 and (self.sim_zero_ns is None or zero < self.sim_zero_ns):
                self.sim_zero_ns = zero
        if self._last_stamp is not None and stamp_ns > self._last_stamp:
            dt = (stamp_ns - self._last_stamp) * 1e-9
        else:
            dt = self.s.io_period_s
        self._last_stamp = stamp_ns
        return chain.commands(test_demand_a, dt)

    def _io_failed(self, stamp_ns: int, demand_a: float, exc: Exception) -> BridgeSample:
        if self.trip is None:
            self.session.n_errors += 1
            self._trip(UNSPEC_FAILURE, f'{self.session.load_name}: {exc}')
        return self._idle(stamp_ns, demand_a)

    def _judge(self, stamp_ns: int, demand_a: float, test_a: float, load_a: float, m,
               raw_t) -> BridgeSample:
        """The checks of one reading (median, limits, stuck, plausibility, temperature)."""
        chain, session = self.chain, self.session
        temp = chain.temperature(raw_t)
        v_raw, i_load = m.voltage_v, m.current_a
        # pack = load - supply: the load's measured current, or (no readback: the analog path)
        # its command, which it holds in CC; the supply's measured (sample_supply), which is less
        # than its CC setting once it droops in CV at the top of a charge
        i_test = (load_a if math.isnan(i_load) else i_load) - session.supply_current_a
        v_filt = chain.median.update(v_raw)
        health, reason = chain.judge(temp, v_raw, load_a, i_load, session.has_temperature,
                                     stamp_ns, raw_t)
        load_on = True
        if reason:
            self._trip(health, reason)
            load_on = self.load_maybe_on
        sample = BridgeSample(stamp_ns, demand_a, test_a, load_a, v_raw, i_load, i_test,
                              v_filt, self.scaling.sim_voltage(v_filt),
                              self.scaling.sim_current(i_test), temp, health, load_on)
        self.last = sample
        return sample

    # ------------------------------------------------------------------ state (snapshots)
    def settings_fingerprint(self) -> str:
        """What a saved state must have been taken with: the chain's settings and the scaling
        (not the watchdog or start timeouts, which do not change any reply)."""
        import hashlib
        import json
        from dataclasses import asdict
        d = asdict(self.s)
        for k in ('watchdog_periods', 'first_command_timeout_s', 'reconnect_s'):
            d.pop(k, None)
        d['scaling'] = asdict(self.scaling)
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()

    def get_state(self) -> dict:
        """Everything a later reply depends on, as JSON-able data: the chain's (the command
        path's slew limiter, the median windows, every protection's debounce counters), the last
        stamp and sample, and the session's (counters, the emulator's own state over its control
        link in lockstep). Only an active, untripped bridge has a state worth continuing from."""
        from dataclasses import asdict
        with self.lock:
            if self._state != BridgeState.ACTIVE or self.trip is not None:
                raise RuntimeError(f'the bridge is {self._state}'
                                   + (f' (TRIP {self.trip.name}: {self.trip.reason})' if self.trip
                                      else '') + ': no state to continue from')
            session = self.session.get_state()
            chain = self.chain.get_state()
            temperature_c = chain.pop('temperature_c')
            return {
                'version': 1,
                'fingerprint': self.settings_fingerprint(),
                'lockstep': self.s.lockstep,
                **chain,
                'last_stamp': self._last_stamp,
                'last': None if self.last is None else asdict(self.last),
                'temperature_c': temperature_c,
                **session,
            }

    def set_state(self, st: dict) -> None:
        """Continue from :meth:`get_state`'s data; call right after :meth:`activate` (before the
        first demand). The emulator is restored first (its time jumps to the saved time)."""
        with self.lock:
            if st.get('version') != 1:
                raise ValueError(f'unknown bridge state version {st.get("version")!r}')
            if self._state != BridgeState.ACTIVE:
                raise RuntimeError(f'restore needs an active bridge, not {self._state.value!r}')
            if st['fingerprint'] != self.settings_fingerprint():
                raise ValueError('the saved bridge state was taken with other bridge settings '
                                 '(bench, limits, filter or pack scaling differ)')
            if bool(st['lockstep']) != self.s.lockstep:
                raise ValueError(f'the saved bridge state is {"" if st["lockstep"] else "not "}'
                                 f'lockstep, this bridge is {"" if self.s.lockstep else "not "}')
            self.session.restore_emulator(st['emulator'])
            self.chain.set_state(st)
            self._last_stamp = None if st['last_stamp'] is None else int(st['last_stamp'])
            self.last = None if st['last'] is None else BridgeSample(**st['last'])
            self.session.set_state(st)
            self.chain.command.supply_offset_a = self.session.supply_current_a
            self._event(f'restored: continuing after the demand at {self._last_stamp} ns')

    def check_watchdog(self) -> Trip | None:
        """Call every I/O period (a timer): trips when no command came for N periods."""
        now = self.clock_ns()
        with self.lock:
            if self._state != BridgeState.ACTIVE:
                return None
            verdict = self.chain.watchdog_verdict(now)
            return self._trip(*verdict) if verdict else None

    def poll_health(self) -> Trip | None:
        """Low-rate check (about 2 Hz): the load input still on, the error queues empty."""
        with self.lock:
            if self._state != BridgeState.ACTIVE:
                return None
            try:
                reason = self.session.poll()
            except InstrumentError as exc:
                self.session.n_errors += 1
                return self._trip(UNSPEC_FAILURE, f'health poll: {exc}')
            return self._trip(UNSPEC_FAILURE, reason) if reason else None

    def read_logger(self) -> list[tuple[float, float, float, float]]:
        """New samples of the independent logger: (t_s, V, I, T), t_s on sim time
        (:meth:`_logger_on_sim_time`). Never under the demand loop's lock: the logger is
        independent, and a muted one must not stall the loop. A failure is a logger fault
        (diagnostics warn), not a trip; the next read reconnects first."""
        try:
            if self.logger_fault:
                self.session.reconnect_logger()
            if not self.s.lockstep and self.logger_offset_s is None:
                self.logger_offset_s = self.session.logger_clock_offset(self.clock_ns)
            rows = self._logger_on_sim_time(self.session.read_logger())
        except InstrumentError as exc:
            self.logger_faults += 1
            if not self.logger_fault:
                self._event(f'logger fault: {exc}')
            self.logger_fault = str(exc)
            return []
        if self.logger_fault:
            self._event(f'logger back after {self.logger_faults} faults')
        self.logger_fault = ''
        return rows

    def _logger_on_sim_time(self, rows: list) -> list[tuple[float, float, float, float]]:
        """The logger's samples with t_s on sim time. Lockstep: the emulated logger's clock is
        the emulator's, which the demands' stamps move. Realtime: the logger's clock started with
        the logger (the emulator's with the bench process, before the bridge and the sim: #15 saw
        stamps 2-126 s for 120 s of sim time, the first four at 0 A), so its clock minus the
        measured offset to clock_ns, minus sim time 0 on clock_ns. Samples from before sim time 0
        (the bench before the trial) are dropped and counted."""
        if self.s.lockstep or not rows:
            return rows
        zero = self.sim_zero_ns if self.sim_zero_ns is not None else self._sim_zero_first
        if zero is None or self.logger_offset_s is None:
            self.logger_dropped += len(rows)
            return []
        shift = self.logger_offset_s + zero * 1e-9
        out = [(t - shift, v, i, temp) for t, v, i, temp in rows if t - shift >= 0.0]
        self.logger_dropped += len(rows) - len(out)
        return out

    def diagnostics(self) -> list[dict]:
        ok = self.trip is None and self._state in (BridgeState.ACTIVE, BridgeState.INACTIVE)
        level = 0 if ok else 2
        if self.trip is None and (self.chain.warning or self.logger_fault):
            level = 1
        c = self.command.counters
        values = {
            'state': str(self._state), 'steps': str(self.n_steps), 'errors': str(self.n_errors),
            'temperature_c': f'{self.temperature_c:.2f}',
            'thermal_warning': str(self.thermal.warning), 'voltage_warning': self.vlimits.warning,
            'clamped_low': str(c.low), 'clamped_high': str(c.high), 'slew_limited': str(c.slew),
            'load_range_clamped': str(c.load_range),   # a non-finite demand trips: no count
            'supply_current_a': f'{self.supply_current_a:.4f}',
            'demand_publisher': self.authority.report()['publisher'] or 'none yet',
            'demand_publisher_node': self.authority.owner_name,
            'foreign_demands': str(self.authority.foreign_demands),
            'logger_fault': self.logger_fault, 'logger_faults': str(self.logger_faults),
            'logger_before_sim_zero': str(self.logger_dropped),
        }
        if self.open_circuit_v == self.open_circuit_v:   # measured at activation (0 A, nothing on)
            values['open_circuit_v'] = f'{self.open_circuit_v:.6f}'
            values[contract.OPEN_CIRCUIT_CELL_KEY] = f'{self.open_circuit_v / self.scaling.test_series:.6f}'
        for k, v in self.idn.items():
            values[f'{k}_idn'] = v
        for k, d in self.readback.items():
            for kk, vv in d.items():
                values[f'{k}_{kk}'] = f'{vv:g}' if isinstance(vv, float | int) else str(vv)
        for k, d in self.unavailable.items():      # backstops it does not have: never 'set'
            for kk, why in d.items():
                values[f'{k}_{kk}_unavailable'] = why
        msg = (f'TRIP {self.trip.name}: {self.trip.reason}' if self.trip
               else f'{self._state}' + (f'; logger fault: {self.logger_fault}'
                                        if self.logger_fault else ''))
        out = [{'level': level, 'name': contract.BRIDGE_INSTRUMENTS_STATUS, 'message': msg,
                'values': values}]
        safe = self.safe
        if safe is not None:     # the supervisor reads what the bridge confirmed from here
            out.append({'level': 0 if safe.confirmed else 2, 'name': SAFE_STATE_STATUS,
                        'message': safe.message, 'values': {
                            'confirmed': str(safe.confirmed).lower(),
                            'sequence': str(safe.sequence), 'attempts': str(safe.attempts),
                            'reconnects': str(safe.reconnects), 'retries': str(safe.retries),
                            'problems': '; '.join(safe.problems),
                            **{k.replace(' ', '_'): _value(v)
                               for k, v in safe.readings.items()},
                            **{f'{k}_link': v for k, v in safe.link.items()}}})
        return out


def _value(v) -> str:
    return f'{v:.4f}' if isinstance(v, float) else str(v)
