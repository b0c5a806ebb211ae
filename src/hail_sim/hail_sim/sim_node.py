"""hail_sim node: runs a trial's plant on the ROS graph (a thin adapter over SimLoop).

    ros2 run hail_sim sim_node --ros-args -p trial:=uuv_lwv_3kt_demo -p mode:=hail -p timing:=lockstep
    python -m hail_sim.sim_node --ros-args --params-file sim.yaml

Modes: `pure` (the plant's own pack) or `hail` (the bridge's voltage closes the loop; the
plant's pack runs alongside as the twin). Timing:
- `asap` (pure only): as fast as the kernels go, /clock published;
- `lockstep` (hail): period j+1 runs only when the bridge's reply to period j has arrived;
  deterministic, /clock published, a reply timeout ends the run ("bridge lost");
- `realtime`: absolute deadlines on a dedicated thread with the best scheduling the host grants;
  a late reply holds the last voltage (a missed exchange); overrun policy continue/hold/trip.
Services /hail/sim/snapshot, /hail/sim/pause, /hail/sim/stop. While paused the plant stands still,
the demand is 0 A (lockstep: a 0 A keep-alive for the pending period every PAUSED_TICK_S, so the
bridge's command watchdog stays fed; its replies are not used) and the telemetry is repeated every
PAUSED_TICK_S wall seconds, so a live view and the supervisor's silence checks still see the node.
In lockstep HAIL against a bridge that offers /hail/bridge/state (the emulated bench), every
snapshot is taken at a period boundary (the bridge has answered demand j and waits for j+1) and
holds the bridge's complete state, the emulator's included, next to the plant arrays; a snapshot
that cannot get it ends the run (no partial snapshot); one asked for while paused also holds the
reply held for the pending demand, which a run resumed from it uses instead of asking again.
Resuming from such a snapshot needs a bridge restored from the same file (bridge parameter
restore_from); the sim checks that before its first demand. On finishing it prints one line
`HAIL_SIM_RESULT {json}` and exits 0 (duration, SOC stop, stop request) or 3 (bridge trip,
simulation error, lost bridge, overrun trip).
"""

from __future__ import annotations

import json
import sys
import threading
import time

from hail_msgs_py import contract
from hail_msgs_py import records as r
from hail_msgs_py.ros import RecordPublisher, create_record_subscription, run_node

from .sim_loop import FINISH_BRIDGE, FINISH_ERROR, SimLoop

PARAMETERS = {
    'trial': 'trial name (config/trials) or YAML path (required)',
    'fidelity': "switching | averaged (default: the trial's)",
    'mode': 'pure | hail (default pure)',
    'timing': 'asap | lockstep | realtime (default: asap for pure, lockstep for hail)',
    'duration_s': 'run length in sim seconds, 0 = the mission duration',
    'telemetry_rate_hz': 'pack/drive state rate in sim time (default 50)',
    'snapshot_dir': 'directory for snapshots ("" = none)',
    'snapshot_period_s': 'sim seconds between periodic snapshots, 0 = only on request',
    'snapshot_keep': 'snapshots kept (default 5)',
    'resume_from': 'snapshot path, or "latest" in snapshot_dir ("" = fresh start)',
    'reply_timeout_s': 'lockstep: wall seconds without a reply before the run ends (default 5)',
    'overrun_policy': 'realtime: continue | hold | trip (default trip)',
    'max_consecutive_overruns': 'realtime trip: consecutive overruns (default 10)',
    'trip_lateness_ms': 'realtime trip: one tick this late (default 50)',
    'grace_s': 'realtime: startup grace period, wall seconds (default 1)',
    'realtime_priority': 'SCHED_FIFO priority to ask for, 0 = do not ask (default 80)',
    'realtime_cpu': 'CPU to pin the realtime thread to, -1 = no pinning',
    'min_state_subscribers': 'start only when /hail/sim/pack_state has this many reliable readers (recorder, '
                             'supervisor...; default 0)',
    'min_demand_subscribers': 'hail: start only when the demand topic has this many readers (default 1: '
                              'the bridge; 2 with a recorder)',
    'start_timeout_s': 'wall seconds to wait for those readers before giving up (default 60)',
    'recorder_lead_periods': 'lockstep HAIL: run at most this many periods ahead of the recorder\'s '
                             '/hail/recorder/progress, 0 = do not wait for it (default 0; hail trial: 2000)',
    'recorder_timeout_s': 'lockstep HAIL: wall seconds the sim waits for the recorder before the run '
                          'fails (default 10)',
    'bridge_state': 'lockstep HAIL: snapshots hold the bridge state (/hail/bridge/state): auto (when '
                    'the bridge offers it) | required | none (default auto)',
}

EXIT_OK, EXIT_FAILED = 0, 3


class _Yield:
    """`await _Yield()` in a coroutine callback: give the executor one turn."""

    def __await__(self):
        yield
PAUSED_TICK_S = 0.1  # wall seconds between telemetry repeats (and keep-alives) while paused


class SimNode:
    def __init__(self, rclpy):
        from rclpy.node import Node
        from std_srvs.srv import SetBool, Trigger

        from .config import load_trial
        from .plant import Plant
        from hail_msgs_py.snapshot import SnapshotStore, config_hash, load_snapshot, read_json_member

        self.rclpy = rclpy
        self.node = node = Node(contract.SIM_NODE)
        p = {
            k: node.declare_parameter(k, v).value
            for k, v in (
                ('trial', ''),
                ('fidelity', ''),
                ('mode', 'pure'),
                ('timing', ''),
                ('duration_s', 0.0),
                ('telemetry_rate_hz', contract.TELEMETRY_RATE_HZ),
                ('snapshot_dir', ''),
                ('snapshot_period_s', 0.0),
                ('snapshot_keep', 5),
                ('resume_from', ''),
                ('reply_timeout_s', 5.0),
                ('overrun_policy', 'trip'),
                ('max_consecutive_overruns', 10),
                ('trip_lateness_ms', 50.0),
                ('grace_s', 1.0),
                ('realtime_priority', 80),
                ('realtime_cpu', -1),
                ('min_state_subscribers', 0),
                ('min_demand_subscribers', 1),
                ('start_timeout_s', 60.0),
                ('bridge_state', 'auto'),
                ('recorder_lead_periods', 0),
                ('recorder_timeout_s', 10.0),
            )
        }
        self.p = p
        if not p['trial']:
            raise ValueError('parameter trial is required')
        if p['mode'] not in ('pure', 'hail'):
            raise ValueError(f'parameter mode must be pure or hail, not {p["mode"]!r}')
        self.hail = p['mode'] == 'hail'
        self.timing = p['timing'] or ('lockstep' if self.hail else 'asap')
        allowed = ('lockstep', 'realtime') if self.hail else ('asap', 'realtime')
        if self.timing not in allowed:
            raise ValueError(
                f'timing {self.timing!r} is not valid in {p["mode"]} mode ({", ".join(allowed)})'
            )
        if p['bridge_state'] not in ('auto', 'required', 'none'):
            raise ValueError(f'parameter bridge_state must be auto, required or none, '
                             f'not {p["bridge_state"]!r}')
        self.rt = load_trial(p['trial'])
        plant = Plant(self.rt, p['fidelity'] or None)
        self.loop = SimLoop(plant, hail=self.hail, duration_s=p['duration_s'] or None)
        self.hash = config_hash(self.rt.trial, self.rt.vehicle, self.rt.mission, plant.fidelity)
        self.store = SnapshotStore(p['snapshot_dir'], keep=p['snapshot_keep']) if p['snapshot_dir'] else None
        self.resumed_from = ''
        self.resume_bridge = None  # the bridge state in the snapshot resumed from
        self.resume_held: r.PackFeedback | None = None  # its held reply (a paused snapshot)
        if p['resume_from']:
            path = self.store.latest() if p['resume_from'] == 'latest' and self.store else p['resume_from']
            if path is None:
                raise ValueError(f'resume_from=latest but no snapshot in {p["snapshot_dir"]!r}')
            arrays, meta = load_snapshot(path, expect_config_hash=self.hash)
            self.loop.restore_arrays(arrays)
            self.resumed_from = str(path)
            self.resume_bridge = read_json_member(arrays, 'bridge_state')
            held = read_json_member(arrays, 'held_reply')
            if held is not None:
                held['health'] = r.PackHealth(held['health'])
                self.resume_held = r.PackFeedback(**held)
        period = self.loop.period_ns * 1e-9
        self.telemetry_every = max(1, round(1.0 / (p['telemetry_rate_hz'] * period)))
        self.snapshot_every = round(p['snapshot_period_s'] / period) if p['snapshot_period_s'] > 0 else 0
        self.pub = {
            k: RecordPublisher(node, k) for k in ('sim_pack_state', 'drive_state', 'clock', 'diagnostics')
        }
        if self.hail:
            self.pub['twin_pack_state'] = RecordPublisher(node, 'twin_pack_state')
            self.pub['pack_current_demand'] = RecordPublisher(node, 'pack_current_demand')
            create_record_subscription(node, 'pack_feedback', self._on_feedback)
        from rclpy.callback_groups import MutuallyExclusiveCallbackGroup

        # its own group: in lockstep HAIL the reply waits for the next period boundary, and a
        # callback group stays busy while its coroutine waits (the default group would stall
        # the loop that is to reach that boundary)
        node.create_service(Trigger, contract.SERVICES['snapshot'].name, self._srv_snapshot,
                            callback_group=MutuallyExclusiveCallbackGroup())
        # lockstep HAIL: snapshots coupled with the bridge's state (decided once the bridge is there)
        self.bridge_cli = None
        self.coupled: bool | None = False  # None: lockstep HAIL, not decided yet (at start)
        self.snapshot_due = ''
        self.snapshot_waiters: list = []
        self.snap_pending: dict | None = None
        self.telemetry_stamp_ns: int | None = None   # the stamp telemetry was last published for
        self.final_taken = False
        if self.hail and self.timing == 'lockstep' and p['bridge_state'] != 'none':
            self.bridge_cli = node.create_client(Trigger, contract.SERVICES['bridge_state'].name)
            self.coupled = None
        elif self.resume_bridge is not None:
            raise ValueError(f'{self.resumed_from} holds a bridge state: it resumes only in lockstep '
                             f'HAIL with bridge_state auto or required')
        # pacing: a lockstep run waits for a starved recorder instead of outrunning it (a reliable
        # KEEP_LAST reader that lags by more than the depth loses messages)
        self.recorded_ns = -1
        self.deferred: r.PackCurrentDemand | None = None
        self.sync_pending: tuple | None = None   # a snapshot waiting for the bag to reach it
        self.deferred_since = 0.0
        self.recorder_waits = 0   # demands held back until the recorder caught up
        if self.hail and self.timing == 'lockstep' and p['recorder_lead_periods'] > 0:
            create_record_subscription(node, 'recorder_progress', self._on_recorder_progress)
        node.create_service(SetBool, contract.SERVICES['pause'].name, self._srv_pause)
        node.create_service(Trigger, contract.SERVICES['stop'].name, self._srv_stop)
        node.create_timer(1.0 / contract.DIAGNOSTICS_RATE_HZ, self._publish_diagnostics)
        self.paused = False
        self.last_paused_tick = 0.0
        self.started = False
        self.done = threading.Event()
        self.exit_code = EXIT_OK
        self.extra_reason = ''
        self.last_progress = time.monotonic()
        self.wall_start = None
        self.latest_fb: r.PackFeedback | None = None
        self.held_fb: r.PackFeedback | None = None  # lockstep reply received while paused
        self.missed_exchanges = 0
        self.rt_loop = None
        self.rt_got: dict = {}
        self.last_snapshot = ''
        self.log = node.get_logger()
        self.log.info(
            f'trial {self.rt.trial.name}: {p["mode"]} / {self.timing}, {plant.fidelity} at '
            f'h = {plant.h * 1e6:g} us, I/O period {period * 1e3:g} ms, '
            f'{self.loop.n_periods} periods'
            + (f', resumed from {self.resumed_from}' if self.resumed_from else '')
        )

    # -- shared ----------------------------------------------------------------------------------
    def _reliable_readers(self, key: str) -> int:
        """Matched readers that must not miss anything: reliable ones, so a best-effort monitor
        started before the trial does not stand in for the recorder."""
        from rclpy.qos import ReliabilityPolicy
        pub = self.pub[key]
        infos = self.node.get_subscriptions_info_by_topic(pub.spec.name)
        reliable = sum(1 for i in infos if i.qos_profile.reliability == ReliabilityPolicy.RELIABLE)
        return min(reliable, pub.subscription_count())

    def _readers_ready(self) -> bool:
        """Nothing is published before every expected reader (bridge, recorder) is matched: a
        bag must hold the first period too."""
        if self._reliable_readers('sim_pack_state') < self.p['min_state_subscribers']:
            return False
        if self.hail:
            if self._reliable_readers('pack_current_demand') < self.p['min_demand_subscribers']:
                return False
            # exactly one: a second bridge would drive a second load with every demand (a dead
            # bridge's participant can linger in discovery for a while after a restart)
            if self._bridges() != 1:
                return False
        return True

    def _bridges(self) -> int:
        return self.node.count_publishers(contract.TOPICS['pack_feedback'].name)

    def _wait_for_readers(self, executor) -> None:
        deadline = time.monotonic() + self.p['start_timeout_s']
        while not self._readers_ready():
            if time.monotonic() > deadline:
                raise TimeoutError(f"readers not matched within {self.p['start_timeout_s']} s "
                                   f"(need {self.p['min_state_subscribers']} on pack_state"
                                   + (f", {self.p['min_demand_subscribers']} on the demand and one "
                                      f"bridge, {self._bridges()} publish "
                                      f"{contract.TOPICS['pack_feedback'].name}" if self.hail else '')
                                   + ')')
            executor.spin_once(timeout_sec=0.02)
        if self.bridge_cli is not None:
            try:
                self._decide_coupling(executor)
            except (RuntimeError, TimeoutError) as e:  # the run ends before its first demand
                self._finish(f'start: {e}', failed=True)

    def _decide_coupling(self, executor) -> None:
        """Lockstep HAIL: does the bridge keep state that a snapshot must hold (it offers
        /hail/bridge/state)? A resumed run must agree with the snapshot it resumes from."""
        required = self.p['bridge_state'] == 'required' or self.resume_bridge is not None
        wait = self.p['start_timeout_s'] if required else 1.0
        offered = self.bridge_cli.wait_for_service(timeout_sec=wait)
        name = contract.SERVICES['bridge_state'].name
        if required and not offered:
            raise RuntimeError(f'bridge_state: the bridge offers no {name} within {wait:g} s'
                               + (f' and {self.resumed_from} holds a bridge state' if self.resume_bridge
                                  else ''))
        if offered and self.resumed_from and self.resume_bridge is None:
            raise RuntimeError(f'{self.resumed_from} holds no bridge state but this bridge keeps one '
                               f'({name}): resuming would not continue the bench where it was')
        if offered:
            # one state query before the first demand: the bridge can give its state (the reply
            # path is matched too), and a resumed run's bridge was restored from the same snapshot
            st = self._bridge_state_now(executor)
            if self.resume_bridge is not None:
                want, got = self.resume_bridge['core']['last_stamp'], st['core']['last_stamp']
                if got != want:
                    raise RuntimeError(f'the bridge was not restored from {self.resumed_from}: its last '
                                       f'demand was at {got} ns, the snapshot\'s at {want} ns (start it '
                                       f'with restore_from:={self.resumed_from})')
        self.coupled = offered
        self.log.info(f'snapshots {"hold" if self.coupled else "do not hold"} the bridge state')

    def _bridge_state_now(self, executor) -> dict:
        """The bridge state, waiting for it (start-up only: the executor is spun here). A request
        made while the reply path is still being matched can go unanswered: asked again."""
        from std_srvs.srv import Trigger

        deadline = time.monotonic() + self.p['start_timeout_s']
        while time.monotonic() < deadline:
            fut = self.bridge_cli.call_async(Trigger.Request())
            t_ask = time.monotonic()
            while not fut.done() and time.monotonic() - t_ask < 2.0:
                executor.spin_once(timeout_sec=0.02)
            if fut.done():
                resp = fut.result()
                if not resp.success:
                    raise RuntimeError(f'the bridge cannot give its state: {resp.message}')
                return json.loads(resp.message)
            self.bridge_cli.remove_pending_request(fut)
        raise TimeoutError(f'no reply from {contract.SERVICES["bridge_state"].name} within '
                           f'{self.p["start_timeout_s"]} s')

    def _after_period(self) -> None:
        j = self.loop.period
        if j % self.telemetry_every == 0 or self.loop.finished:
            self._publish_telemetry()
        if self.snapshot_every and j % self.snapshot_every == 0 and self.store:
            if self.coupled:
                self.snapshot_due = 'periodic'  # taken with the bridge state before the next demand
            else:
                self._snapshot('periodic')

    def _publish_telemetry(self) -> None:
        self.telemetry_stamp_ns = self.loop.stamp_ns
        sim, twin, drive = self.loop.telemetry()
        self.pub['sim_pack_state'].publish(sim)
        self.pub['drive_state'].publish(drive)
        if self.hail:
            self.pub['twin_pack_state'].publish(twin)
        if self.timing != 'realtime':
            self.pub['clock'].publish(r.ClockTick(self.loop.stamp_ns))

    def _snapshot(self, reason: str, bridge_state: dict | None = None,
                  held_reply: r.PackFeedback | None = None) -> str:
        from hail_msgs_py.snapshot import json_member

        arrays = self.loop.state_arrays()
        if bridge_state is not None:
            arrays['bridge_state'] = json_member(bridge_state)
        if held_reply is not None:  # paused: the bridge's answer to the pending demand
            arrays['held_reply'] = json_member({'stamp_ns': held_reply.stamp_ns,
                                                'voltage_v': held_reply.voltage_v,
                                                'current_a': held_reply.current_a,
                                                'temperature_c': held_reply.temperature_c,
                                                'health': int(held_reply.health),
                                                'load_on': bool(held_reply.load_on)})
        path = self.store.save(
            arrays,
            step_index=self.loop.plant.step_index,
            sim_time_s=self.loop.plant.t,
            config_hash=self.hash,
            reason=reason,
            extra={'trial': self.rt.trial.name, 'mode': self.p['mode'], 'timing': self.timing,
                   'bridge_state': bridge_state is not None},
        )
        self.last_snapshot = str(path)
        return self.last_snapshot

    def _finish(self, extra_reason: str = '', failed: bool = False) -> None:
        if self.done.is_set():
            return
        if extra_reason:
            self.extra_reason = extra_reason
            self.loop.request_stop()
        if failed or self.loop.finished in (FINISH_BRIDGE, FINISH_ERROR):
            self.exit_code = EXIT_FAILED
        if self.telemetry_stamp_ns != self.loop.stamp_ns:   # the last period's, once
            self._publish_telemetry()
        if self.store and self.coupled is False:
            self._snapshot('final')
        elif self.store and not self.final_taken:
            self.log.info('no final snapshot: the run did not end at a period boundary with the '
                          'bridge state (the last one is ' + (self.last_snapshot or 'none') + ')')
        for w in self.snapshot_waiters:
            w.set_result((False, f'the run ended ({self.extra_reason or self.loop.finish_text}) '
                                 f'before a period boundary'))
        self.snapshot_waiters = []
        e = self.loop.energies()
        result = {
            'trial': self.rt.trial.name,
            'mode': self.p['mode'],
            'timing': self.timing,
            'fidelity': self.loop.plant.fidelity,
            'reason': self.extra_reason or self.loop.finish_text,
            'exit_code': self.exit_code,
            'periods': self.loop.period,
            'sim_time_s': self.loop.plant.t,
            'wall_s': time.monotonic() - self.wall_start if self.wall_start else 0.0,
            'soc': self.loop.plant.soc,
            'battery_j': e['battery_j'],
            'hail_j': e['hail_j'],
            'twin_j': e['twin_j'],
            'charge_c': e['charge_c'],
            'duplicates': int(self.loop.LI[1]),
            'missed_exchanges': self.missed_exchanges,
            'recorder_waits': self.recorder_waits,
            'last_snapshot': self.last_snapshot,
            'resumed_from': self.resumed_from,
            # per topic, this process only (a restarted sim counts from its restart)
            'published': {p.spec.name: p.count for k, p in self.pub.items() if k != 'diagnostics'},
        }
        if self.rt_loop is not None:
            result['timing_stats'] = self.rt_loop.stats()
            result['scheduling'] = self.rt_got
        print('HAIL_SIM_RESULT ' + json.dumps(result), flush=True)
        # the supervisor ends the trial on this (bridge to safe state, then the bag)
        self.pub['diagnostics'].publish(r.DiagnosticsReport(self.loop.stamp_ns, (self._loop_status(result),)))
        self.log.info(f'finished: {result["reason"]}')
        self.done.set()

    # -- lockstep --------------------------------------------------------------------------------
    def _on_feedback(self, fb: r.PackFeedback) -> None:
        if self.timing == 'realtime':
            self.latest_fb = fb
            return
        if not self.started or self.done.is_set():
            return
        if self.paused:
            # the first reply is the real one (to the demand sent before the pause); later ones
            # answer keep-alives and only feed the bridge's watchdog
            if self.held_fb is None and fb.stamp_ns == self.loop.LI[0]:
                self.held_fb = fb
            return
        self._lockstep_step(fb)

    def _lockstep_step(self, fb: r.PackFeedback) -> None:
        from .sim_loop import LoopProtocolError

        try:
            demand = self.loop.on_feedback(fb)
        except LoopProtocolError as e:
            self._finish(f'loop protocol error: {e}', failed=True)
            return
        if demand is None and not self.loop.finished:
            return  # a duplicate
        self.last_progress = time.monotonic()
        self._after_period()
        if self.coupled and self.store:
            # a period boundary: the bridge has answered and waits for the next demand
            reason = self.snapshot_due or ('request' if self.snapshot_waiters else '')
            if demand is None and self.loop.finished not in (FINISH_BRIDGE, FINISH_ERROR):
                reason = 'final'
            if reason:
                if self._recorder_behind(self.telemetry_stamp_ns, lead_periods=0):
                    # a snapshot is a point the bag has reached: a sim killed later resumes from
                    # it, and what its writers still held for a starved recorder is sent again
                    self.sync_pending, self.deferred_since = (reason, demand), time.monotonic()
                    self.recorder_waits += 1
                    return
                self._coupled_snapshot(reason, demand)
                return
        self._continue(demand)

    def _continue(self, demand) -> None:
        if demand is None:
            self._finish()
        elif self._recorder_behind(demand.stamp_ns):
            self.deferred, self.deferred_since = demand, time.monotonic()
            self.recorder_waits += 1
        else:
            self.pub['pack_current_demand'].publish(demand)

    def _recorder_behind(self, stamp_ns: int | None, lead_periods: int | None = None) -> bool:
        """Pacing on, and the recorder's newest pack state is more than `lead_periods` (default:
        the parameter) before `stamp_ns`; 0: it has not written `stamp_ns` yet."""
        if self.p['recorder_lead_periods'] <= 0 or stamp_ns is None:
            return False
        lead = self.p['recorder_lead_periods'] if lead_periods is None else lead_periods
        return stamp_ns - self.recorded_ns > lead * self.loop.period_ns

    def _on_recorder_progress(self, tick: r.ClockTick) -> None:
        self.recorded_ns = max(self.recorded_ns, tick.stamp_ns)
        if self.sync_pending is not None:
            if not self._recorder_behind(self.telemetry_stamp_ns, lead_periods=0):
                self._take_synced_snapshot()
            return
        self._send_deferred()

    def _take_synced_snapshot(self) -> None:
        if self.sync_pending is None or self.done.is_set():
            return
        (reason, demand), self.sync_pending = self.sync_pending, None
        self._coupled_snapshot(reason, demand)

    def _send_deferred(self, force: bool = False) -> None:
        if self.deferred is None or self.done.is_set():
            return
        if force or not self._recorder_behind(self.deferred.stamp_ns):
            demand, self.deferred = self.deferred, None
            self.last_progress = time.monotonic()   # the reply timeout runs from the send
            self.pub['pack_current_demand'].publish(demand)

    def _coupled_snapshot(self, reason: str, demand) -> None:
        """Ask the bridge for its state; the snapshot is written, and the next demand sent, when
        it answers (the executor keeps running: no blocking call inside a callback)."""
        from std_srvs.srv import Trigger

        self.snapshot_due = ''
        waiters, self.snapshot_waiters = self.snapshot_waiters, []
        self.snap_pending = {'reason': reason, 'demand': demand, 't0': time.monotonic(), 'waiters': waiters}
        self.bridge_cli.call_async(Trigger.Request()).add_done_callback(self._on_bridge_state)

    def _on_bridge_state(self, fut) -> None:
        pend = self.snap_pending
        if pend is None or self.done.is_set():
            return  # answered after the run ended (a timeout): nothing to save
        self.snap_pending = None
        try:
            resp = fut.result()
            if resp is None or not resp.success:
                raise RuntimeError(resp.message if resp is not None else 'no reply')
            path = self._snapshot(pend['reason'], bridge_state=json.loads(resp.message))
        except Exception as e:  # noqa: BLE001 - the run ends: no partial snapshot, named reason
            self._snapshot_failed(pend, f'the bridge state was not obtained: {e}')
            return
        if pend['reason'] == 'final':
            self.final_taken = True
        for w in pend['waiters']:
            w.set_result((True, path))
        self._continue(pend['demand'])

    def _snapshot_failed(self, pend: dict, why: str) -> None:
        msg = f'snapshot ({pend["reason"]}) at {self.loop.plant.t:.3f} s sim time failed: {why}'
        self.log.error(msg)
        for w in pend['waiters']:
            w.set_result((False, msg))
        self._finish(msg, failed=True)

    def _lockstep_watch(self) -> None:
        if self.done.is_set():
            return
        if self.snap_pending is not None:
            if time.monotonic() - self.snap_pending['t0'] > self.p['reply_timeout_s']:
                pend, self.snap_pending = self.snap_pending, None
                self._snapshot_failed(pend, f'no reply from the bridge state service within '
                                            f'{self.p["reply_timeout_s"]} s')
            return
        if not self.started:  # the readers are matched (spin waited for them): go
            self.started = True
            self.wall_start = self.last_progress = time.monotonic()
            demand = self.loop.start()
            held, self.resume_held = self.resume_held, None
            if demand is not None and held is not None and held.stamp_ns == demand.stamp_ns:
                self._lockstep_step(held)  # answered before the (paused) snapshot: not sent again
                return
            if demand is None:
                self._finish()
            else:
                self.pub['pack_current_demand'].publish(demand)
            return
        if self.paused:
            self._paused_tick(keepalive=self.hail)
            return
        if self.deferred is not None or self.sync_pending is not None:
            waited = time.monotonic() - self.deferred_since
            if waited > self.p['recorder_timeout_s']:
                self._finish(f'recorder lost: the bag holds nothing after {self.recorded_ns / 1e9:.3f} s '
                             f'sim time and the run waited {waited:.1f} s for it', failed=True)
            return
        if time.monotonic() - self.last_progress > self.p['reply_timeout_s']:
            self._finish(
                f'bridge lost: no reply to the demand at {self.loop.LI[0] / 1e9:.3f} s sim '
                f'time within {self.p["reply_timeout_s"]} s',
                failed=True,
            )

    # -- asap ------------------------------------------------------------------------------------
    def _run_asap(self, executor) -> None:
        self.started = True
        self.wall_start = time.monotonic()
        chunk = self.telemetry_every
        while not self.done.is_set():
            executor.spin_once(timeout_sec=0.0)
            if self.paused:
                executor.spin_once(timeout_sec=0.05)
                self._paused_tick(keepalive=False)
                continue
            if self.loop.finished or self.loop.advance(chunk) is None:
                self._finish()
                break
            self._after_period()

    # -- realtime --------------------------------------------------------------------------------
    def _run_realtime(self) -> None:
        from hail_msgs_py.realtime import DeadlineLoop, OverrunPolicy, release_realtime, request_realtime

        p = self.p
        if p['realtime_priority'] > 0:
            self.rt_got = request_realtime(
                priority=p['realtime_priority'], cpu=p['realtime_cpu'] if p['realtime_cpu'] >= 0 else None
            )
        self.log.info(f'realtime scheduling: {self.rt_got or "not requested"}')
        policy = OverrunPolicy(
            p['overrun_policy'],
            p['max_consecutive_overruns'],
            int(p['trip_lateness_ms'] * 1e6),
            int(p['grace_s'] * 1e9),
        )
        loop = self.rt_loop = DeadlineLoop(self.loop.period_ns)
        self.started = True
        self.wall_start = time.monotonic()
        try:
            while not self.done.is_set():
                tick = loop.wait_next()
                action = policy.decide(tick, loop)
                if action == 'trip':
                    self._finish(f'overrun trip: {policy.tripped_reason}', failed=True)
                    break
                if self.paused:
                    self._paused_tick(keepalive=False)
                if self.paused or action == 'hold':
                    pending = self.loop.pending_demand()
                    if self.hail and pending is not None:
                        current = 0.0 if self.paused else pending.current_a
                        held = r.PackCurrentDemand(pending.stamp_ns, current, pending.twin_voltage_v)
                        self.pub['pack_current_demand'].publish(held)
                    continue
                if self.hail:
                    demand, fresh = self.loop.realtime_step(self.latest_fb)
                    if not fresh:
                        self.missed_exchanges += 1
                    if demand is not None:
                        self.pub['pack_current_demand'].publish(demand)
                elif self.loop.advance(1) is None:
                    demand = None
                else:
                    demand = True
                if self.loop.finished or demand is None:
                    self._finish()
                    break
                self._after_period()
        finally:
            if self.rt_got:
                release_realtime()

    def _paused_tick(self, keepalive: bool) -> None:
        now = time.monotonic()
        if now - self.last_paused_tick < PAUSED_TICK_S:
            return
        self.last_paused_tick = now
        self._publish_telemetry()
        pending = self.loop.pending_demand() if keepalive else None
        if pending is not None:
            self.pub['pack_current_demand'].publish(
                r.PackCurrentDemand(pending.stamp_ns, 0.0, pending.twin_voltage_v))

    # -- services and diagnostics ----------------------------------------------------------------
    async def _srv_snapshot(self, req, resp):
        from rclpy.task import Future

        if self.store is None:
            resp.success, resp.message = False, 'no snapshot_dir configured'
        elif self.coupled is False:
            resp.success, resp.message = True, self._snapshot('request')
        elif self.coupled is None:
            resp.success, resp.message = False, ('not started yet: whether a snapshot holds the bridge '
                                                 'state is known once the bridge is there')
        elif self.done.is_set():
            resp.success, resp.message = False, 'the run has ended'
        elif self.paused:
            resp.success, resp.message = await self._paused_snapshot()
        else:  # taken at the next period boundary, with the bridge state
            fut = Future()
            self.snapshot_waiters.append(fut)
            resp.success, resp.message = await fut
        return resp

    async def _paused_snapshot(self) -> tuple[bool, str]:
        """Paused lockstep HAIL: the plant waits with the reply to its pending demand held, and the
        bridge has answered that demand (and the 0 A keep-alives since, all with its stamp). The
        snapshot holds the held reply too: a run resumed from it uses that reply instead of
        sending the demand again. Refused (not written) if the run goes on meanwhile."""
        from std_srvs.srv import Trigger

        t0, limit = time.monotonic(), self.p['reply_timeout_s']
        while self.held_fb is None:  # the demand sent before the pause is still being answered
            if not self.paused or self.done.is_set() or time.monotonic() - t0 > limit:
                return False, 'paused snapshot: no reply held for the pending demand (not written)'
            await _Yield()
        period, held = self.loop.period, self.held_fb
        fut = self.bridge_cli.call_async(Trigger.Request())
        while not fut.done():
            if time.monotonic() - t0 > limit:
                self.bridge_cli.remove_pending_request(fut)
                return False, f'paused snapshot: no bridge state within {limit} s (not written)'
            await _Yield()
        res = fut.result()
        if not res.success:
            return False, f'paused snapshot: the bridge state was not obtained: {res.message}'
        if not self.paused or self.loop.period != period or self.held_fb is not held:
            return False, 'paused snapshot: the run went on while it was taken (not written)'
        return True, self._snapshot('request', bridge_state=json.loads(res.message), held_reply=held)

    def _srv_pause(self, req, resp):
        if self.done.is_set():
            resp.success, resp.message = False, f'the run has finished ({self.loop.finish_text})'
            return resp
        was = self.paused
        if req.data:   # paused as after any sent demand: its reply is held
            self._take_synced_snapshot()
            self._send_deferred(force=True)
        self.paused = bool(req.data)
        self.last_paused_tick = 0.0
        if was and not self.paused:
            self.last_progress = time.monotonic()
            if self.held_fb is not None and self.timing == 'lockstep':
                fb, self.held_fb = self.held_fb, None
                self._lockstep_step(fb)
        resp.success = True
        resp.message = f'{"paused" if self.paused else "running"} at {self.loop.plant.t:.3f} s sim time'
        self._publish_diagnostics()  # live views see the new state now, not up to 1 s later
        return resp

    def _srv_stop(self, req, resp):
        resp.success, resp.message = True, f'stopping at {self.loop.plant.t:.3f} s sim time'
        self._finish('stopped on request')
        return resp

    def _publish_diagnostics(self) -> None:
        bridges = self._bridges() if self.hail and self.started and not self.done.is_set() else 0
        if bridges > 1:
            self._finish(f"{bridges} bridges answer on {contract.TOPICS['pack_feedback'].name}: "
                         f'each would drive its own load with every demand', failed=True)
        self.pub['diagnostics'].publish(r.DiagnosticsReport(self.loop.stamp_ns, (self._loop_status(),)))

    def _loop_status(self, final: dict | None = None) -> r.StatusEntry:
        """The 'hail_sim: loop' status; `final` (the result) marks the last one, finished=true."""
        loop = self.loop
        state = ('finished' if final or self.done.is_set() else 'paused' if self.paused
                 else 'running' if self.started else 'waiting for readers')
        values = [
            ('state', state),
            ('trial', self.rt.trial.name),
            ('mode', self.p['mode']),
            ('timing', self.timing),
            ('period', str(loop.period)),
            ('sim_time_s', f'{loop.plant.t:.6f}'),
            ('duration_s', f'{loop.n_periods * loop.period_ns * 1e-9:.6f}'),
            ('soc', f'{loop.plant.soc:.6f}'),
            ('paused', str(self.paused)),
            ('missed_exchanges', str(self.missed_exchanges)),
            ('duplicates', str(int(loop.LI[1]))),
            ('recorder_waits', str(self.recorder_waits)),
        ]
        if self.wall_start:
            values.append(('wall_s', f'{time.monotonic() - self.wall_start:.3f}'))
        if self.rt_loop is not None:
            values += [
                (k, f'{v:.3f}' if isinstance(v, float) else str(v)) for k, v in self.rt_loop.stats().items()
            ]
            values.append(('scheduler', str(self.rt_got.get('scheduler', 'default'))))
        level = r.Level.OK if not self.missed_exchanges else r.Level.WARN
        message = loop.finish_text
        if final:
            values += [('finished', 'true'), ('exit_code', str(final['exit_code']))]
            level = r.Level.OK if final['exit_code'] == EXIT_OK else r.Level.ERROR
            message = final['reason']
        return r.StatusEntry(level, f'{contract.SIM_NODE}: loop', message, self.rt.trial.name, tuple(values))

    # -- main ------------------------------------------------------------------------------------
    def spin(self) -> None:
        from rclpy.executors import SingleThreadedExecutor

        executor = SingleThreadedExecutor()
        executor.add_node(self.node)
        self._wait_for_readers(executor)
        self.log.info(f'readers matched: running ({self.timing})')
        if self.timing == 'asap':
            self._run_asap(executor)
        elif self.timing == 'lockstep':
            self.node.create_timer(0.05, self._lockstep_watch)
            while not self.done.is_set():
                executor.spin_once(timeout_sec=0.1)
        else:
            # the executor (callbacks, services) on a helper thread; the deadline loop on this one
            t = threading.Thread(target=self._spin_executor, args=(executor,), daemon=True)
            t.start()
            self._run_realtime()
        # let the last messages reach their readers before the participant disappears
        from rclpy.duration import Duration

        for pub in self.pub.values():
            pub.publisher.wait_for_all_acked(Duration(seconds=2.0))

    def on_interrupt(self) -> int:
        if not self.done.is_set():
            self._finish('interrupted (SIGINT/SIGTERM)')
        return self.exit_code

    def _spin_executor(self, executor) -> None:
        while not self.done.is_set():
            try:
                executor.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: BLE001 - the context is shutting down
                return


def main(argv=None) -> int:
    return run_node('hail_sim', __doc__.split('\n')[0], PARAMETERS, SimNode, argv)


if __name__ == '__main__':
    sys.exit(main())
