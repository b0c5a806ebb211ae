"""BridgeCore: one I/O period of the hardware bridge, composed of the safety chain and the
instrument session, and the owner of the bridge's lifecycle state.

Plain Python (no rclpy); the lifecycle node is a thin adapter. Per demand:

    sim pack current --eq 2.1--> test-pack current --clamp/slew--> + supply --> load command
    --quantise--> write / read (one round trip) --> median filter --eq 2.2--> sim pack volts

:class:`~.safety.SafetyChain` decides (thermal trip, LM35 at 45 C; two-tier voltage limits;
readback plausibility and stuck readings; the command watchdog), :class:`~.session.InstrumentSession`
talks to the instruments. Any trip or instrument error drives every instrument to the safe state
(supply output off, then load current 0 and input off) and is latched with a reason.

Currents here are positive when discharging (as :mod:`hail_msgs_py.records`).
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass

from ..errors import InstrumentError
from .lifecycle import TRANSITIONS, BridgeState
from .safety import (DEAD, GOOD, HEALTH_NAMES, OVERHEAT, OVERVOLTAGE, TEMP_MEDIAN_WINDOW,
                     UNSPEC_FAILURE, WATCHDOG, SafetyChain, Trip)
from .scaling import PackScaling
from .session import InstrumentSession, Instruments
from .settings import LOCKSTEP_WATCHDOG_S, CoreSettings

__all__ = ['DEAD', 'GOOD', 'HEALTH_NAMES', 'LOCKSTEP_WATCHDOG_S', 'OVERHEAT', 'OVERVOLTAGE',
           'TEMP_MEDIAN_WINDOW', 'UNSPEC_FAILURE', 'WATCHDOG', 'BridgeCore', 'BridgeSample',
           'BridgeState', 'CoreSettings', 'InstrumentSession', 'Instruments', 'SafetyChain',
           'Trip']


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

    def _new_chain(self) -> SafetyChain:
        return SafetyChain(self.s, self.session.supply_current_a, self.period_ns)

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
                problems = self.safe_state()
                self._enter(BridgeState.UNCONFIGURED)
                self._event(f'configure failed: {exc}' + (f' (safe state: {problems})'
                                                           if problems else ''))
                raise
            self._enter(BridgeState.INACTIVE)
            self._event('configured: ' + ', '.join(f'{k}={v!r}' for k, v in self.idn.items()))

    def activate(self) -> None:
        with self.lock:
            if self._state != BridgeState.INACTIVE:
                raise RuntimeError(f'activate from state {self._state.value!r}')
            try:
                # test-pack current 0: the load takes exactly what the supply will give
                self.session.activate(self.chain.command.load_command(0.0))
            except InstrumentError as exc:
                problems = self.safe_state()
                self._event(f'activate failed: {exc}; safe state problems: {problems}')
                raise
            self.chain.arm(self.clock_ns())
            self._last_stamp = None
            self._enter(BridgeState.ACTIVE)
            self._event('active: load input on')

    def deactivate(self) -> list[str]:
        with self.lock:
            problems = self.safe_state()
            if self._state == BridgeState.ACTIVE:
                self._enter(BridgeState.INACTIVE)
            self._event('deactivated: safe state' + (f' ({problems})' if problems else ''))
            return problems

    def abandon_activation(self) -> list[str]:
        """Back to inactive with the instruments safe (e.g. a restore that failed)."""
        with self.lock:
            problems = self.safe_state()
            if self._state == BridgeState.ACTIVE:
                self._enter(BridgeState.INACTIVE)
            return problems

    def shutdown(self) -> list[str]:
        with self.lock:
            problems = self.safe_state()
            self._enter(BridgeState.FINALIZED)
            self.session.close()
            self._event('shut down: safe state' + (f' ({problems})' if problems else ''))
            return problems

    def safe_state(self) -> list[str]:
        """Supply off, then load current 0 and input off. Never raises."""
        with self.lock:
            return self.session.safe_state()

    # ------------------------------------------------------------------ the loop
    def _event(self, text: str) -> None:
        self.events.append(text)
        if len(self.events) > 1000:
            del self.events[:100]

    def _trip(self, health: int, reason: str) -> Trip:
        problems = self.safe_state()
        self.trip = Trip(health, reason, self.clock_ns(), problems)
        self._enter(BridgeState.TRIPPED)
        self._event(f'TRIP {self.trip.name}: {reason}' +
                    (f'; safe state problems: {problems}' if problems else '; safe state reached'))
        return self.trip

    def _idle(self, stamp_ns: int, demand_a: float) -> BridgeSample:
        health = self.trip.health if self.trip else GOOD
        v = self.last.v_filt if self.last else math.nan
        return BridgeSample(stamp_ns, demand_a, 0.0, 0.0, math.nan, math.nan, 0.0, v,
                            self.scaling.sim_voltage(v), 0.0, self.temperature_c, health, False)

    def step(self, stamp_ns: int, demand_a: float) -> BridgeSample:
        """Answer one demand (sim pack current, + discharge) for the period starting at stamp:
        the chain's command, the session's write and read, the chain's verdict."""
        now = self.clock_ns()
        with self.lock:
            chain, session = self.chain, self.session
            chain.feed(now)
            if self._state != BridgeState.ACTIVE:
                return self._idle(stamp_ns, demand_a)
            if self._last_stamp is not None and stamp_ns > self._last_stamp:
                dt = (stamp_ns - self._last_stamp) * 1e-9
            else:
                dt = self.s.io_period_s
            self._last_stamp = stamp_ns
            test_a, load_a = chain.commands(self.scaling.test_current(demand_a), dt)
            try:
                session.write(stamp_ns, load_a)
                m, raw_t = session.read()
                temp = chain.temperature(raw_t)
            except InstrumentError as exc:
                session.n_errors += 1
                self._trip(UNSPEC_FAILURE, f'{session.load_name}: {exc}')
                return self._idle(stamp_ns, demand_a)
            v_raw, i_load = m.voltage_v, m.current_a
            i_test = (i_load - session.supply_current_a) if not math.isnan(i_load) else test_a
            v_filt = chain.median.update(v_raw)
            health, reason = chain.judge(temp, v_raw, load_a, i_load, session.has_temperature)
            load_on = True
            if reason:
                self._trip(health, reason)
                load_on = False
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
        for k in ('watchdog_periods', 'first_command_timeout_s'):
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
        """New samples of the independent logger: (t_s, V, I, T)."""
        with self.lock:
            try:
                return self.session.read_logger()
            except InstrumentError as exc:
                self._event(f'logger: {exc}')
                return []

    def diagnostics(self) -> list[dict]:
        ok = self.trip is None and self._state in (BridgeState.ACTIVE, BridgeState.INACTIVE)
        level = 0 if ok else 2
        if self.trip is None and self.chain.warning:
            level = 1
        c = self.command.counters
        values = {
            'state': str(self._state), 'steps': str(self.n_steps), 'errors': str(self.n_errors),
            'temperature_c': f'{self.temperature_c:.2f}',
            'thermal_warning': str(self.thermal.warning), 'voltage_warning': self.vlimits.warning,
            'clamped_low': str(c.low), 'clamped_high': str(c.high), 'slew_limited': str(c.slew),
            'nonfinite_demands': str(c.nonfinite), 'load_range_clamped': str(c.load_range),
            'supply_current_a': f'{self.supply_current_a:.4f}',
        }
        for k, v in self.idn.items():
            values[f'{k}_idn'] = v
        for k, d in self.readback.items():
            for kk, vv in d.items():
                values[f'{k}_{kk}'] = f'{vv:g}'
        msg = (f'TRIP {self.trip.name}: {self.trip.reason}' if self.trip
               else f'{self._state}')
        return [{'level': level, 'name': 'hail_bridge: instruments', 'message': msg,
                 'values': values}]
