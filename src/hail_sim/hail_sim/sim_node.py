"""hail_sim node: runs a run manifest's plant on the ROS graph (a thin adapter over SimLoop).

    ros2 run hail_sim sim_node --ros-args -p manifest:=run/manifest.json -p result_file:=run/sim.json
    python -m hail_sim.sim_node --ros-args --params-file sim.yaml

The run comes from its manifest (hail_msgs_py.manifest, written by `hail trial`; parameter
`manifest`): the trial, vehicle, mission and cell (resolved, SI: no trial YAML is read), the mode,
timing, fidelity, duration, snapshot period and overrun policy. The node checks at start that its
loop runs the manifest's plant step, I/O period and number of periods. The other parameters
(below, or `--help`) are how this process runs: snapshots, timeouts, readers, scheduling.

Modes: `pure` (the plant's own pack) or `hail` (the bridge's voltage closes the loop; the
plant's pack runs alongside as the twin). Timing (one driver each, hail_sim.sim_drivers):
- `asap` (pure only): as fast as the kernels go, /clock published;
- `lockstep` (hail): period j+1 runs only when the bridge's reply to period j has arrived;
  deterministic, /clock published, a reply timeout ends the run ("bridge lost");
- `realtime`: absolute deadlines on a dedicated thread with the best scheduling the host grants;
  a late reply holds the last voltage (a missed exchange); the periods a late tick skipped run on
  the current the load held; overrun policy continue/hold/trip/budget.
Services sim/snapshot, sim/pause, sim/stop (names relative to the node's namespace, /hail unless
`-r __ns:=NS`, as every topic but /clock and /diagnostics). While paused the plant stands still,
the demand is 0 A (lockstep: a 0 A keep-alive for the pending period every PAUSED_TICK_S, so the
bridge's command watchdog stays fed; its replies are not used) and the telemetry is repeated every
PAUSED_TICK_S wall seconds, so a live view and the supervisor's silence checks still see the node.
In lockstep HAIL against a bridge that offers bridge/state (the emulated bench), every
snapshot is taken at a period boundary (the bridge has answered demand j and waits for j+1) and
holds the bridge's complete state, the emulator's included, next to the plant arrays; a snapshot
that cannot get it ends the run (no partial snapshot); one asked for while paused also holds the
reply held for the pending demand, which a run resumed from it uses instead of asking again.
Resuming from such a snapshot needs a bridge restored from the same file (bridge parameter
restore_from); the sim checks that before its first demand.

On finishing it writes its result (one JSON object: trial, mode, timing, fidelity, reason,
exit_code, periods, sim_time_s, wall_s, soc, energies, duplicates, missed_exchanges,
recorder_waits, last_snapshot, resumed_from, published counts; realtime: timing_stats, scheduling)
to `result_file`, atomically (a file there is complete; one left from an earlier process is removed
at start), publishes a last diagnostics report (finished=true) and exits 0 (duration, SOC stop,
stop request) or 3 (bridge trip, simulation error, lost bridge or recorder, overrun trip). A bad
manifest or parameter: exit 2, no result.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from pathlib import Path

from hail_msgs_py import contract
from hail_msgs_py import records as r
from hail_msgs_py.ros import (Param, RecordPublisher, check_namespace, create_record_subscription,
                              declare_parameters, published_values, run_node, supervised_service)

from .sim_loop import FINISH_BRIDGE, FINISH_ERROR, SimLoop

PARAMS = [
    Param('manifest', '', 'the run manifest: manifest.json or its run directory (required); the trial, '
          'mode, timing, fidelity, duration, snapshot period and overrun policy come from it'),
    Param('result_file', '', 'where the result (JSON) is written on finishing ("" = nowhere)'),
    Param('telemetry_rate_hz', contract.TELEMETRY_RATE_HZ, 'pack/drive state rate in sim time', 'Hz',
          min=1e-3),
    Param('snapshot_dir', '', 'directory for snapshots ("" = none)'),
    Param('snapshot_keep', 5, 'snapshots kept', min=1),
    Param('resume_from', '', 'snapshot path, or "latest" in snapshot_dir ("" = fresh start)'),
    Param('reply_timeout_s', 5.0, 'lockstep: wall time without a reply before the run ends', 's', min=1e-3),
    Param('max_consecutive_overruns', 10, 'realtime, overrun policy trip: consecutive overruns that trip',
          min=1),
    Param('trip_lateness_ms', 50.0, 'realtime, overrun policy trip: one tick this late trips', 'ms', min=0.0),
    Param('max_hold_ms', 1000.0, 'realtime, overrun policy budget: one hold of the load\'s set point '
          '(a late tick and the periods it skipped) longer than this trips', 'ms', min=0.0),
    Param('charge_error_budget_pct', 0.1, 'realtime HAIL, overrun policy budget: the charge lateness '
          'moved that the sim did not account, in % of the charge moved so far, that trips', '%',
          min=0.0),
    Param('grace_s', 1.0, 'realtime: start-up grace period, wall time', 's', min=0.0),
    Param('realtime_priority', 80, 'realtime: SCHED_FIFO priority to ask for, 0 = do not ask', min=0, max=99),
    Param('realtime_cpu', -1, 'realtime: CPU to pin the deadline thread to, -1 = no pinning', min=-1),
    Param('min_state_subscribers', 0, 'start only when sim/pack_state has this many reliable '
          'readers (recorder, supervisor...)', min=0),
    Param('min_demand_subscribers', 1, 'hail: start only when the demand topic has this many readers '
          '(1: the bridge; 2 with a recorder)', min=0),
    Param('start_timeout_s', 60.0, 'wall time to wait for those readers (and the bridge state service) '
          'before giving up', 's', min=0.0),
    Param('recorder_lead_periods', 0, "lockstep HAIL: run at most this many periods ahead of the "
          "recorder's recorder/progress, 0 = do not wait for it (hail trial: 2000)", 'periods', min=0),
    Param('recorder_timeout_s', 10.0, 'lockstep HAIL: wall time the sim waits for the recorder before '
          'the run fails', 's', min=1e-3),
    Param('supervised', False, "started by hail trial: sim/snapshot, sim/pause and sim/stop answer only "
          "the trial's supervisor and runner from the first moment (false: anyone, unless a "
          "supervisor is on the graph)"),
    Param('bridge_state', 'auto', 'lockstep HAIL: snapshots hold the bridge state (bridge/state): '
          'auto (when the bridge offers it) | required | none'),
]

EXIT_OK, EXIT_FAILED = 0, 3
PAUSED_TICK_S = 0.1  # wall seconds between telemetry repeats (and keep-alives) while paused


class SimNode:
    """What every timing mode shares: parameters, the plant and its loop, publishers, services,
    snapshot files, pause, diagnostics and the result. The loop itself is run by the driver of the
    manifest's timing (:mod:`hail_sim.sim_drivers`)."""

    def __init__(self, rclpy):
        from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
        from rclpy.node import Node
        from std_srvs.srv import SetBool, Trigger

        from hail_msgs_py.manifest import load_manifest
        from hail_msgs_py.snapshot import SnapshotStore

        from .sim_drivers import driver_class

        self.rclpy = rclpy
        self.node = node = Node(contract.SIM_NODE, namespace=contract.DEFAULT_NAMESPACE)
        self.p = p = declare_parameters(node, PARAMS)
        if not p['manifest']:
            raise ValueError('parameter manifest is required (the run manifest: the trial, mode, timing, '
                             'fidelity, duration, snapshot period and overrun policy come from it)')
        if p['bridge_state'] not in ('auto', 'required', 'none'):
            raise ValueError(f'parameter bridge_state must be auto, required or none, '
                             f'not {p["bridge_state"]!r}')
        self.result_file = self._result_path(p['result_file'])
        self.manifest = m = load_manifest(p['manifest'])
        check_namespace(node, m)
        self.timing_spec = t = m.timing
        self.mode, self.timing = t.mode, t.timing
        self.hail = self.mode == 'hail'
        driver = driver_class(self.mode, self.timing, t.block_samples)
        self.run_name = m.trial.name
        self._build_loop(m)
        self._check_timing()
        if self.hash != m.trial.config_hash:
            raise ValueError(f'{p["manifest"]}: its resolved configs give config hash {self.hash}, the '
                             f'manifest says {m.trial.config_hash} (edited or from another HAIL?)')
        self.store = SnapshotStore(p['snapshot_dir'], keep=p['snapshot_keep']) if p['snapshot_dir'] else None
        self._resume()
        # the sim pack's start (initial_soc_from): the vehicle's, or the test pack's OCV at the start
        rt = getattr(self, 'rt', None)   # a protocol run (hail_sim.protocol_node) has no trial
        self.initial_soc = {'source': 'vehicle' if rt is not None else 'protocol (no sim pack)',
                            'soc': self.loop.plant.soc if rt is not None else None}
        self.start_at_test_pack_ocv = (self.hail and not self.resumed_from and rt is not None
                                       and rt.trial.initial_soc_from == 'test_pack_ocv')
        if self.resumed_from:   # the trial's start as its first sim recorded it (older snapshots: unknown)
            self.initial_soc = self.resume_initial_soc or {'source': 'unknown (resumed)', 'soc': None}
        period = self.loop.period_ns * 1e-9
        self.telemetry_every = max(1, round(1.0 / (p['telemetry_rate_hz'] * period)))
        self.after_period_at: int | None = None   # the period of the last after_period()
        self.snapshot_every = round(t.snapshot_period_s / period) if t.snapshot_period_s > 0 else 0
        self.pub = {
            k: RecordPublisher(node, k) for k in ('sim_pack_state', 'drive_state', 'clock', 'diagnostics')
        }
        # the loop's topics: one exchange a period, or blocks (block-streamed realtime)
        blocks = t.block_samples > 1
        self.demand_key = 'pack_current_demand_block' if blocks else 'pack_current_demand'
        feedback_key = 'pack_feedback_block' if blocks else 'pack_feedback'
        self.feedback_topic = node.resolve_topic_name(contract.TOPICS[feedback_key].name)
        if self.hail:
            self.pub['twin_pack_state'] = RecordPublisher(node, 'twin_pack_state')
            self.pub[self.demand_key] = RecordPublisher(node, self.demand_key)
            create_record_subscription(node, feedback_key, lambda fb: self.driver.on_feedback(fb))
        # its own group: in lockstep HAIL the reply waits for the next period boundary, and a
        # callback group stays busy while its coroutine waits (the default group would stall
        # the loop that is to reach that boundary)
        # only the trial's supervisor (and runner) while it runs: hail_msgs_py.ros.refused_caller
        node.create_service(Trigger, contract.SERVICES['snapshot'].name,
                            supervised_service(node, 'snapshot', self._srv_snapshot, p['supervised']),
                            callback_group=MutuallyExclusiveCallbackGroup())
        node.create_service(SetBool, contract.SERVICES['pause'].name,
                            supervised_service(node, 'pause', self._srv_pause, p['supervised']))
        node.create_service(Trigger, contract.SERVICES['stop'].name,
                            supervised_service(node, 'stop', self._srv_stop, p['supervised']))
        node.create_timer(1.0 / contract.DIAGNOSTICS_RATE_HZ, self.publish_diagnostics)
        self.telemetry_stamp_ns: int | None = None   # the stamp telemetry was last published for
        self.paused = False
        self.last_paused_tick = 0.0
        self.started = False
        self.done = threading.Event()
        # finish() runs once: the stop service (executor thread) and the deadline loop can both
        # call it at once (seen: both wrote the result, one rename failed, the run exited failed)
        self._finish_lock = threading.Lock()
        self._finisher: int | None = None   # the thread running finish()
        self.exit_code = EXIT_OK
        self.extra_reason = ''
        self.wall_start = None
        self.last_snapshot = ''
        self.log = node.get_logger()
        self.driver = driver(self)
        self.log.info(
            f'trial {self.run_name} (run {m.run_id}): {self.mode} / {self.timing}, '
            f'{self.loop.plant.fidelity} at h = {self.loop.h_ns * 1e-3:g} us, '
            f'I/O period {period * 1e3:g} ms, '
            f'{self.loop.n_periods} periods'
            + (f', resumed from {self.resumed_from}' if self.resumed_from else '')
        )

    # -- start-up --------------------------------------------------------------------------------
    def _build_loop(self, m) -> None:
        """The manifest's plant and its loop (``self.loop``), ``self.hash`` (its configuration's, the
        manifest's check) and ``self.compile_s``; a protocol run (hail_sim.protocol_node) builds its
        schedule here instead."""
        from hail_msgs_py.snapshot import config_hash

        from .config import trial_from_resolved
        from .vehicles import make_plant
        self.rt = trial_from_resolved(m.resolved.model_dump(), source=str(self.p['manifest']))
        plant = make_plant(self.rt, m.timing.fidelity)
        self.compile_s = plant.warm()   # before any deadline or reply timeout starts
        if self.compile_s > 0.5:
            self.node.get_logger().info(f'plant kernel compiled in {self.compile_s:.1f} s (a cold numba '
                                        'cache), before the run starts')
        self.loop = SimLoop(plant, hail=self.hail, duration_s=m.timing.duration_s)
        self.hash = config_hash(self.rt.trial, self.rt.vehicle, self.rt.mission, plant.fidelity)

    @staticmethod
    def _result_path(value: str) -> Path | None:
        """The result file, its directory made and writable; an earlier process's file removed (a
        result there is this process's)."""
        if not value:
            return None
        path = Path(value)
        path.parent.mkdir(parents=True, exist_ok=True)
        if not os.access(path.parent, os.W_OK):
            raise ValueError(f'result_file {value!r}: its directory is not writable')
        path.unlink(missing_ok=True)
        return path

    def _check_timing(self) -> None:
        """The loop runs exactly the manifest's step, period and number of periods."""
        t, loop = self.timing_spec, self.loop
        got = (loop.h_ns, loop.period_ns, loop.n_periods)
        want = (t.plant_step_ns, t.io_period_ns, t.n_periods)
        if got != want:
            raise ValueError(f'{self.p["manifest"]}: the plant runs step {got[0]} ns, I/O period '
                             f'{got[1]} ns, {got[2]} periods; the manifest says {want[0]} ns, {want[1]} '
                             f'ns, {want[2]} periods (timing.plant_step_ns, io_period_ns, n_periods)')

    def _resume(self) -> None:
        from hail_msgs_py.snapshot import load_snapshot, read_json_member

        p = self.p
        self.resumed_from = ''
        self.resume_bridge = None  # the bridge state in the snapshot resumed from
        self.resume_held: r.PackFeedback | None = None  # its held reply (a paused snapshot)
        self.resume_initial_soc: dict | None = None  # the trial's start, as the snapshot recorded it
        if not p['resume_from']:
            return
        path = self.store.latest() if p['resume_from'] == 'latest' and self.store else p['resume_from']
        if path is None:
            raise ValueError(f'resume_from=latest but no snapshot in {p["snapshot_dir"]!r}')
        arrays, meta = load_snapshot(path, expect_config_hash=self.hash)
        self.loop.restore_arrays(arrays)
        self.resumed_from = str(path)
        self.resume_bridge = read_json_member(arrays, 'bridge_state')
        self.resume_initial_soc = read_json_member(arrays, 'initial_soc')
        held = read_json_member(arrays, 'held_reply')
        if held is not None:
            held['health'] = r.PackHealth(held['health'])
            self.resume_held = r.PackFeedback(**held)

    def _start_at_test_pack_ocv(self, executor) -> None:
        """initial_soc_from: test_pack_ocv: the test pack's open-circuit voltage a cell, as the
        bridge measured it at activation (0 A, before the supply's output; its instruments status on
        /diagnostics), the SOC where the sim cell's OCV reads it, and the plant rebuilt to start
        there (its configuration hash stays the manifest's: the trial asked for this start)."""
        from .config import with_initial_soc
        from .vehicles import make_plant
        ns, got = self.node.get_namespace(), []

        def on_diagnostics(rep):
            for e in rep.entries:
                value = dict(e.values).get(contract.OPEN_CIRCUIT_CELL_KEY)
                if e.name == contract.BRIDGE_INSTRUMENTS_STATUS and value and contract.from_namespace(e, ns):
                    got.append(float(value))
        sub = create_record_subscription(self.node, 'diagnostics', on_diagnostics)
        deadline = time.monotonic() + self.p['start_timeout_s']
        try:
            while not got:
                if time.monotonic() > deadline:
                    raise TimeoutError(
                        f"initial_soc_from: test_pack_ocv: no open-circuit voltage from the bridge "
                        f"(its '{contract.BRIDGE_INSTRUMENTS_STATUS}' status, value "
                        f"{contract.OPEN_CIRCUIT_CELL_KEY}) within {self.p['start_timeout_s']:g} s")
                executor.spin_once(timeout_sec=0.05)
        finally:
            self.node.destroy_subscription(sub)
        v_cell = got[-1]
        try:
            soc = self.rt.cell.soc_at_ocv(v_cell)
        except ValueError as e:
            raise ValueError(f'initial_soc_from: test_pack_ocv: the test pack reads {e}') from None
        rt = with_initial_soc(self.rt, soc)
        plant = make_plant(rt, self.loop.plant.fidelity)
        plant.warm()
        self.loop = SimLoop(plant, hail=self.hail, duration_s=self.manifest.timing.duration_s)
        self.initial_soc = {'source': 'test_pack_ocv', 'soc': soc, 'open_circuit_cell_v': v_cell,
                            'vehicle_soc': self.rt.vehicle.pack.initial_soc}
        self.log.info(f'initial SOC {soc:.5f}: the sim cell {rt.cell.name} at the test pack\'s open-circuit '
                      f'{v_cell:.5f} V a cell (the vehicle says {self.rt.vehicle.pack.initial_soc:g})')

    def _reliable_readers(self, key: str) -> int:
        """Matched readers that must not miss anything: reliable ones, so a best-effort monitor
        started before the trial does not stand in for the recorder."""
        from rclpy.qos import ReliabilityPolicy
        pub = self.pub[key]
        infos = self.node.get_subscriptions_info_by_topic(pub.topic_name)
        reliable = sum(1 for i in infos if i.qos_profile.reliability == ReliabilityPolicy.RELIABLE)
        return min(reliable, pub.subscription_count())

    def _readers_ready(self) -> bool:
        """Nothing is published before every expected reader (bridge, recorder) is matched: a
        bag must hold the first period too."""
        if self._reliable_readers('sim_pack_state') < self.p['min_state_subscribers']:
            return False
        if self.hail:
            if self._reliable_readers(self.demand_key) < self.p['min_demand_subscribers']:
                return False
            # exactly one: a second bridge would drive a second load with every demand (a dead
            # bridge's participant can linger in discovery for a while after a restart)
            if self._bridges() != 1:
                return False
        return True

    def _bridges(self) -> int:
        return self.node.count_publishers(self.feedback_topic)

    def _wait_for_readers(self, executor) -> None:
        deadline = time.monotonic() + self.p['start_timeout_s']
        while not self._readers_ready():
            if time.monotonic() > deadline:
                raise TimeoutError(f"readers not matched within {self.p['start_timeout_s']} s "
                                   f"(need {self.p['min_state_subscribers']} on pack_state"
                                   + (f", {self.p['min_demand_subscribers']} on the demand and one "
                                      f"bridge, {self._bridges()} publish "
                                      f"{self.feedback_topic}" if self.hail else '')
                                   + ')')
            executor.spin_once(timeout_sec=0.02)

    # -- for the drivers -------------------------------------------------------------------------
    def after_period(self) -> None:
        j = self.loop.period
        # a realtime step can run several periods (those a late tick skipped): on a crossing
        prev, self.after_period_at = self.after_period_at or j - 1, j
        if j // self.telemetry_every != prev // self.telemetry_every or self.loop.finished:
            self.publish_telemetry()
        if self.snapshot_every and j // self.snapshot_every != prev // self.snapshot_every and self.store:
            self.driver.periodic_snapshot()

    def publish_telemetry(self) -> None:
        self.telemetry_stamp_ns = self.loop.stamp_ns
        sim, twin, drive = self.loop.telemetry()
        self.pub['sim_pack_state'].publish(sim)
        self.pub['drive_state'].publish(drive)
        if self.hail:
            self.pub['twin_pack_state'].publish(twin)
        if self.driver.publishes_clock:
            self.pub['clock'].publish(r.ClockTick(self.loop.stamp_ns))

    def paused_tick(self) -> bool:
        """Paused: the telemetry again, every PAUSED_TICK_S wall seconds; True when it went out."""
        now = time.monotonic()
        if now - self.last_paused_tick < PAUSED_TICK_S:
            return False
        self.last_paused_tick = now
        self.publish_telemetry()
        return True

    def snapshot(self, reason: str, bridge_state: dict | None = None,
                 held_reply: r.PackFeedback | None = None) -> str:
        """Writes a snapshot (the plant and loop arrays, and what is given); returns its path."""
        from hail_msgs_py.snapshot import json_member

        arrays = self.loop.state_arrays()
        arrays['initial_soc'] = json_member(self.initial_soc)   # the trial's start, for a resumed run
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
            extra={'trial': self.run_name, 'mode': self.mode, 'timing': self.timing,
                   'bridge_state': bridge_state is not None},
        )
        self.last_snapshot = str(path)
        return self.last_snapshot

    def finish(self, extra_reason: str = '', failed: bool = False) -> None:
        """Ends the run (once): last telemetry, final snapshot, the result, the last diagnostics.
        Called again from inside (a final snapshot that fails), it only marks the reason and the
        failure; from another thread meanwhile, it waits until the first call is done."""
        with self._finish_lock:
            first = self._finisher is None
            if first:
                self._finisher = threading.get_ident()
        if not first:
            if self._finisher == threading.get_ident() and not self.done.is_set():
                if extra_reason:
                    self.extra_reason = extra_reason
                if failed:
                    self.exit_code = EXIT_FAILED
            else:
                self.done.wait(60.0)
            return
        if extra_reason:
            self.extra_reason = extra_reason
            self.loop.request_stop()
        if failed or self.loop.finished in (FINISH_BRIDGE, FINISH_ERROR):
            self.exit_code = EXIT_FAILED
        # on SIGINT/SIGTERM rclpy has shut the context down before this runs: nothing can be
        # published any more, and the result file must still be written (it was not)
        live = self.node.context.ok()
        if live and self.telemetry_stamp_ns != self.loop.stamp_ns:   # the last period's, once
            self.publish_telemetry()
        try:
            self.driver.on_finish()
        except Exception as exc:  # noqa: BLE001 - only once the context is gone; then logged
            if live:
                raise
            self.log.error(f'final snapshot after the shutdown failed: {type(exc).__name__}: {exc}')
        e = self.loop.energies()
        result = {
            'trial': self.run_name,
            'mode': self.mode,
            'timing': self.timing,
            'fidelity': self.loop.plant.fidelity,
            'reason': self.extra_reason or self.loop.finish_text,
            'exit_code': self.exit_code,
            'periods': self.loop.period,
            'sim_time_s': self.loop.plant.t,
            'wall_s': time.monotonic() - self.wall_start if self.wall_start else 0.0,
            'compile_s': self.compile_s,   # before the run, not in wall_s
            'soc': self.loop.plant.soc,
            'initial_soc': self.initial_soc,
            'battery_j': e['battery_j'],
            'hail_j': e['hail_j'],
            'twin_j': e['twin_j'],
            'charge_c': e['charge_c'],
            'duplicates': int(self.loop.LI[1]),
            'missed_exchanges': self.driver.missed_exchanges,
            'recorder_waits': self.driver.recorder_waits,
            'last_snapshot': self.last_snapshot,
            'resumed_from': self.resumed_from,
            # per topic, this process only (a restarted sim counts from its restart)
            'published': {p.topic_name: p.count for k, p in self.pub.items() if k != 'diagnostics'},
        }
        result.update(self.driver.result_extra())
        self._write_result(result)
        # the supervisor ends the trial on this (bridge to safe state, then the bag)
        if live:
            self.pub['diagnostics'].publish(r.DiagnosticsReport(self.loop.stamp_ns,
                                                                (self._loop_status(result),)))
        self.log.info(f'finished: {result["reason"]}')
        self.done.set()

    def _write_result(self, result: dict) -> None:
        from hail_msgs_py.manifest import write_json_atomic

        if self.result_file is None:
            return
        try:
            write_json_atomic(self.result_file, result)
        except OSError as e:  # the run's outcome is unknown to whoever asked for it
            self.log.error(f'result not written to {self.result_file}: {e}')
            self.exit_code = EXIT_FAILED

    # -- services and diagnostics ----------------------------------------------------------------
    async def _srv_snapshot(self, req, resp):
        if self.store is None:
            resp.success, resp.message = False, 'no snapshot_dir configured'
        else:
            resp.success, resp.message = await self.driver.request_snapshot()
        return resp

    def _srv_pause(self, req, resp):
        if self.done.is_set():
            resp.success, resp.message = False, f'the run has finished ({self.loop.finish_text})'
            return resp
        was = self.paused
        if req.data:
            self.driver.before_pause()
        self.paused = bool(req.data)
        self.last_paused_tick = 0.0
        if was and not self.paused:
            self.driver.on_resume()
        resp.success = True
        resp.message = f'{"paused" if self.paused else "running"} at {self.loop.plant.t:.3f} s sim time'
        self.publish_diagnostics()  # live views see the new state now, not up to 1 s later
        return resp

    def _srv_stop(self, req, resp):
        resp.success, resp.message = True, f'stopping at {self.loop.plant.t:.3f} s sim time'
        self.finish('stopped on request')
        return resp

    def publish_diagnostics(self) -> None:
        bridges = self._bridges() if self.hail and self.started and not self.done.is_set() else 0
        if bridges > 1:
            self.finish(f"{bridges} bridges answer on {self.feedback_topic}: "
                        f'each would drive its own load with every demand', failed=True)
        self.pub['diagnostics'].publish(r.DiagnosticsReport(self.loop.stamp_ns, (self._loop_status(),)))

    def _loop_status(self, final: dict | None = None) -> r.StatusEntry:
        """The 'hail_sim: loop' status; `final` (the result) marks the last one, finished=true."""
        loop = self.loop
        state = ('finished' if final or self.done.is_set() else 'paused' if self.paused
                 else 'running' if self.started else 'waiting for readers')
        missed = self.driver.missed_exchanges
        values = [
            ('state', state),
            ('trial', self.run_name),
            ('mode', self.mode),
            ('timing', self.timing),
            ('period', str(loop.period)),
            ('sim_time_s', f'{loop.plant.t:.6f}'),
            ('duration_s', f'{loop.n_periods * loop.period_ns * 1e-9:.6f}'),
            ('soc', f'{loop.plant.soc:.6f}'),
            ('paused', str(self.paused)),
            ('missed_exchanges', str(missed)),
            ('duplicates', str(int(loop.LI[1]))),
            ('recorder_waits', str(self.driver.recorder_waits)),
        ]
        if self.wall_start:
            values.append(('wall_s', f'{time.monotonic() - self.wall_start:.3f}'))
        values += self.driver.status_values()
        values += published_values(p for k, p in self.pub.items() if k != 'diagnostics')
        level = r.Level.OK if not missed else r.Level.WARN
        message = loop.finish_text
        if final:
            values += [('finished', 'true'), ('exit_code', str(final['exit_code']))]
            level = r.Level.OK if final['exit_code'] == EXIT_OK else r.Level.ERROR
            message = final['reason']
        return r.StatusEntry(level, f'{contract.SIM_NODE}: loop', message, self.run_name, tuple(values))

    # -- main ------------------------------------------------------------------------------------
    def spin(self) -> None:
        from rclpy.duration import Duration
        from rclpy.executors import SingleThreadedExecutor

        executor = SingleThreadedExecutor()
        executor.add_node(self.node)
        self._wait_for_readers(executor)
        if self.start_at_test_pack_ocv:
            try:
                self._start_at_test_pack_ocv(executor)
            except (TimeoutError, ValueError) as e:  # ConfigError: below the mission's soc_stop...
                self.finish(f'start: {e}', failed=True)
        if not self.done.is_set():
            self.driver.prepare(executor)
            self.log.info(f'readers matched: running ({self.timing})')
            self.driver.run(executor)
        # let the last messages reach their readers before the participant disappears (the
        # supervisor ends the trial on the last diagnostics report: on a loaded machine 2 s was
        # not always enough)
        for pub in self.pub.values():
            pub.publisher.wait_for_all_acked(Duration(seconds=10.0))

    def on_interrupt(self) -> int:
        if not self.done.is_set():
            self.finish('interrupted (SIGINT/SIGTERM)')
        return self.exit_code


def main(argv=None) -> int:
    from hail_msgs_py.lifeline import die_with_parent
    die_with_parent()  # SIGTERM when `hail trial` ends, however: the sim stops
    return run_node('hail_sim', __doc__.split('\n')[0], PARAMS, SimNode, argv)


if __name__ == '__main__':
    sys.exit(main())
