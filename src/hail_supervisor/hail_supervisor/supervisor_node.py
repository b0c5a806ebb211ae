"""hail_supervisor node: enforces the trial's limits and runs the shutdown sequence.

    ros2 run hail_supervisor supervisor --ros-args -p manifest:=<run>/manifest.json
    python -m hail_supervisor.supervisor_node --ros-args --params-file <run>/params/supervisor.yaml

Checks (hail_supervisor.limits, with the limits of the run manifest, resolved from the trial's
`limits` section, and its test pack): SOC window, test-pack cell voltage (over the test pack's
cells in series), temperature, the independent logger (its own readings against the same limits,
and against the loop's: a stuck or open sensor in the loop cannot blind the supervisor), bridge
trips, stale data and lost nodes, and the bridge's lifecycle
(hail_bridge/transition_event: a bridge that leaves `active` unasked, by error processing or a
shutdown or deactivate from elsewhere, is a safe stop); every event goes to
supervisor/events (so into the bag) with its action. On end_trial or safe_stop, and when the
sim reports it finished, it runs the shutdown sequence once: the bridge to its safe state first
(lifecycle deactivate), then the sim (sim/stop), then the bag (recorder/close), each
step reported as an event, and exits 0 (trial complete) or 3 (trial failed). The bridge step says
what the bridge confirmed by reading its instruments back (its `hail_bridge: safe state` status
on /diagnostics, published with the deactivation): OK with the readings, or ERROR "safe state NOT
confirmed: <what failed>"; a bridge that reports nothing is not taken for safe. A lost sim with the
`restart` action is reported as an event for the trial runner, which owns the processes.

Operator commands (`hail command`, `hail monitor`) come here, not to the sim, so each one is
checked against the trial's state and recorded: supervisor/safe_stop, supervisor/pause
(SetBool) and supervisor/snapshot (Trigger) forward to the sim and publish the request and
the sim's confirmation as `operator.*` events. /diagnostics once a second: the limits in force, the
age of each watched source and the shutdown state.

Every name is relative, in the node's namespace (/hail, or `-r __ns:=NS`): the services it calls
(the sim's, the recorder's, the bridge's lifecycle `hail_bridge/get_state`) are its trial's. Of the
global /diagnostics it heeds only its own namespace's statuses (another rig's sim finishing is not
this trial's end).
"""

from __future__ import annotations

import sys
import threading
import time

from hail_msgs_py import contract
from hail_msgs_py import records as r
from hail_msgs_py.manifest import load_manifest
from hail_msgs_py.contract import from_namespace
from hail_msgs_py.ros import (Param, RecordPublisher, check_namespace, create_record_subscription,
                              declare_parameters, run_node)

from .limits import Action, LimitEvent, LimitMonitor, limits_of

PARAMETERS = (
    Param('manifest', '', 'the run manifest (manifest.json of a run directory; required): limits, '
          'test pack, pure or hail'),
    Param('check_period_s', 0.1, 'wall time between silence checks', 's', min=0.001),
    Param('service_timeout_s', 5.0, 'wall time to wait for each shutdown step', 's', min=0.1),
)
EXIT_COMPLETE, EXIT_FAILED = 0, 3
BRIDGE_SAFE_STATUS = f'{contract.BRIDGE_NODE}: safe state'   # the bridge's read-back safe state
_TRANSITION_INTO = {'deactivating': 'deactivate', 'shuttingdown': 'shutdown', 'errorprocessing': 'error',
                    'cleaningup': 'cleanup', 'configuring': 'configure', 'activating': 'activate'}


def _each_feedback(check):
    """Block-streamed realtime: a feedback block checked as its first sample that is not GOOD
    (or with the load off), else its last one (one check a block: the heartbeat, the trip)."""
    def check_block(block, now):
        bad = [f for f in block.samples if f.health != r.PackHealth.GOOD or not f.load_on]
        return check(bad[0] if bad else block.samples[-1], now)
    return check_block


class Supervisor:
    def __init__(self, rclpy):
        from rclpy.callback_groups import ReentrantCallbackGroup
        from rclpy.node import Node
        from std_srvs.srv import SetBool, Trigger

        self.rclpy = rclpy
        self.node = node = Node(contract.SUPERVISOR_NODE, namespace=contract.DEFAULT_NAMESPACE)
        self.namespace = node.get_namespace()
        p = declare_parameters(node, PARAMETERS)
        if not p['manifest']:
            raise ValueError('parameter manifest is required (a run directory\'s manifest.json)')
        self.manifest = m = load_manifest(p['manifest'])
        check_namespace(node, m)
        self.check_period = p['check_period_s']
        self.timeout = p['service_timeout_s']
        hail = m.timing.mode == 'hail'
        # a pure run has no bridge: only the sim's silence matters
        watch = ('sim', 'bridge') if hail else ('sim',)
        self.bridge_node = contract.BRIDGE_NODE if hail else ''
        self.cfg = cfg = limits_of(m)
        measured_start = m.resolved.trial.get('initial_soc_from') == 'test_pack_ocv'
        self.monitor = LimitMonitor(cfg, test_series=m.test_pack.series if hail else 0, watched=watch,
                                    check_soc_start=not measured_start)
        self.log = node.get_logger()
        self.events = RecordPublisher(node, 'events')
        # latched: the recorder (and a monitor started later) gets it whenever it joins
        self.manifest_topic = RecordPublisher(node, 'run_manifest')
        self.manifest_topic.publish(r.Text(m.model_dump_json()))
        self.group = ReentrantCallbackGroup()
        self.sequence_started = threading.Event()
        self.done = threading.Event()
        self.exit_code = EXIT_COMPLETE
        mon = self.monitor
        # Two nodes, two executors. The data (subscriptions, timers) on a single-threaded one:
        # rclpy's multi-threaded executor spins on entities whose callbacks are still running,
        # which cost 80 % of a core at 100 Hz of feedback and delayed operator commands by 0.5 s.
        # Services and clients on a second node with a multi-threaded executor: a service call
        # forwarded to the sim blocks one thread while another completes the reply.
        self.ops = Node(contract.SUPERVISOR_OPERATOR_NODE, namespace=self.namespace)
        self.data_lock = threading.Lock()  # the data callbacks and the diagnostics timer
        for key, check in (('sim_pack_state', mon.on_sim_pack), ('test_pack_state', mon.on_test_pack),
                           ('test_pack_temperature', mon.on_temperature), ('pack_feedback', mon.on_feedback),
                           ('logger_pack_state', mon.on_logger),
                           ('pack_feedback_block', _each_feedback(mon.on_feedback))):
            create_record_subscription(node, key, self._checked(check))
        create_record_subscription(node, 'diagnostics', self._on_diagnostics)
        self.bridge_state = ''  # the bridge's lifecycle state, as its transition events tell
        self.bridge_trip_text = ''  # the bridge's trip and its reason, from its diagnostics
        self.bridge_safe: tuple[int, bool, str] | None = None   # its last safe-state status
        if hail:
            from lifecycle_msgs.msg import TransitionEvent
            # rcl's lifecycle publisher: reliable, volatile, depth 10 (the default profile)
            node.create_subscription(TransitionEvent, contract.BRIDGE_TRANSITION_EVENT,
                                     self._on_bridge_transition, 10)
        self.sim_finished = False
        # once the trial is ending, silence is expected: stop checking it
        node.create_timer(self.check_period, self._check_silence)
        ops = self.ops
        ops.create_service(Trigger, contract.SERVICES['safe_stop'].name, self._srv_safe_stop,
                           callback_group=self.group)
        ops.create_service(SetBool, contract.SERVICES['operator_pause'].name, self._srv_pause,
                           callback_group=self.group)
        ops.create_service(Trigger, contract.SERVICES['operator_snapshot'].name, self._srv_snapshot,
                           callback_group=self.group)
        self.diagnostics = RecordPublisher(node, 'diagnostics')
        node.create_timer(1.0 / contract.DIAGNOSTICS_RATE_HZ, self._publish_diagnostics)
        self.paused = False
        self.sequence_reason = ''
        self._clients = {}
        # made now, not at the first command: matching a new client takes about 0.1 s
        for key, srv_type in (('pause', SetBool), ('snapshot', Trigger), ('stop', Trigger),
                              ('close_bag', Trigger)):
            self._client(srv_type, contract.SERVICES[key].name)
        self._event('supervisor.start', r.Level.OK, f'supervising with limits {cfg.model_dump(mode="json")}',
                    (('watch', ','.join(watch)), ('run_id', m.run_id),
                     ('test_series', str(self.monitor.test_series))))

    # -- events ----------------------------------------------------------------------------------
    def _event(self, name: str, level: r.Level, message: str, values=()) -> None:
        stamp = self.node.get_clock().now().nanoseconds
        # every event names its run: two trials in one namespace of one domain share this topic
        values = tuple(v for v in values if v[0] != 'run_id') + (('run_id', self.manifest.run_id),)
        self.events.publish(r.DiagnosticsReport(stamp, (r.StatusEntry(level, name, message, 'hail_supervisor',
                                                                       values),)))
        # rclpy binds a severity to each call site: one call per severity
        if level >= r.Level.ERROR:
            self.log.error(f'{name}: {message}')
        elif level == r.Level.WARN:
            self.log.warning(f'{name}: {message}')
        else:
            self.log.info(f'{name}: {message}')

    def _checked(self, check):
        def callback(record):
            with self.data_lock:
                self._handle(check(record, time.monotonic()))
        return callback

    def _check_silence(self) -> None:
        if self.sequence_started.is_set():
            return
        with self.data_lock:
            self._handle(self.monitor.check_silence(time.monotonic()))

    def _handle(self, events: list[LimitEvent]) -> None:
        for e in events:
            st = e.to_status()
            st = r.StatusEntry(st.level, st.name, st.message, st.hardware_id,
                               st.values + (('run_id', self.manifest.run_id),))
            self.events.publish(r.DiagnosticsReport(self.node.get_clock().now().nanoseconds, (st,)))
            self.log.warning(f'{st.name}: {e.message} -> {e.action.value}')
            if e.action in (Action.END_TRIAL, Action.SAFE_STOP):
                self._start_sequence(e.message, failed=e.action == Action.SAFE_STOP)
            elif e.action == Action.RESTART:
                self.monitor.rearm(e.kind)

    def _on_diagnostics(self, rep: r.DiagnosticsReport) -> None:
        with self.data_lock:
            self._on_diagnostics_locked(rep)

    def _on_diagnostics_locked(self, rep: r.DiagnosticsReport) -> None:
        for e in rep.entries:
            if not from_namespace(e, self.namespace):  # another rig in this domain
                continue
            if e.name == BRIDGE_SAFE_STATUS:
                v = dict(e.values)
                self.bridge_safe = (int(v.get('sequence', '0')), v.get('confirmed') == 'true',
                                    e.message)
            if e.name == f'{contract.SIM_NODE}: loop' and dict(e.values).get('finished') == 'true':
                failed = dict(e.values).get('exit_code', '0') != '0'
                self.sim_finished = True
                self._event('trial.sim_finished', r.Level.ERROR if failed else r.Level.OK, e.message)
                self._start_sequence(f'the sim finished: {e.message}', failed=failed)
            elif e.name == contract.BRIDGE_INSTRUMENTS_STATUS and e.message.startswith('TRIP '):
                self.bridge_trip_text = e.message  # 'TRIP <health>: <reason>'
            elif e.name == f'{contract.RECORDER_NODE}: disk' and e.level >= r.Level.ERROR:
                # the recorder's disk is filling: a safe stop with the reason, before data is lost
                # (it also asks for one through supervisor/safe_stop; either starts it, once)
                self._handle(self.monitor.fire('disk', r.Level.ERROR, Action.SAFE_STOP,
                                               f'recorder: {e.message}',
                                               free_bytes=dict(e.values).get('free_bytes', '')))

    def _on_bridge_transition(self, ev) -> None:
        with self.data_lock:
            self.bridge_state = ev.goal_state.label
            # rcl leaves the transition's label empty in these events: named by where it goes
            what = ev.transition.label or _TRANSITION_INTO.get(ev.goal_state.label,
                                                               f'transition {ev.transition.id}')
            self._handle(self.monitor.on_bridge_transition(
                what, ev.start_state.label, ev.goal_state.label, asked=self.sequence_started.is_set()))

    def _srv_safe_stop(self, req, resp):
        resp.success = not self.sequence_started.is_set()
        resp.message = 'safe stop started' if resp.success else 'a shutdown is already in progress'
        self._event('operator.safe_stop', r.Level.WARN, 'safe stop requested by the operator')
        self._start_sequence('operator safe stop', failed=True)
        return resp

    def _forward(self, key: str, srv_type, request, what: str):
        """An operator command: refused once the trial is ending, else forwarded to the sim.
        Returns (success, message); the request and the outcome become events (so the bag has
        them): operator.<what>, then operator.<what>.done or .failed."""
        self._event(f'operator.{what}', r.Level.OK, f'{what} requested by the operator')
        if self.sequence_started.is_set():
            ok, msg = False, f'refused: the trial is shutting down ({self.sequence_reason})'
        else:
            res, err = self._call(srv_type, contract.SERVICES[key].name, request)
            ok, msg = (bool(res.success), res.message) if res is not None else (False, f'sim: {err}')
        self._event(f'operator.{what}.done' if ok else f'operator.{what}.failed',
                    r.Level.OK if ok else r.Level.WARN, msg)
        return ok, msg

    def _srv_pause(self, req, resp):
        from std_srvs.srv import SetBool
        pause = bool(req.data)
        resp.success, resp.message = self._forward('pause', SetBool, SetBool.Request(data=pause),
                                                   'pause' if pause else 'resume')
        if resp.success:
            self.paused = pause
        return resp

    def _srv_snapshot(self, req, resp):
        from std_srvs.srv import Trigger
        resp.success, resp.message = self._forward('snapshot', Trigger, Trigger.Request(), 'snapshot')
        return resp

    def _publish_diagnostics(self) -> None:
        with self.data_lock:
            self._publish_diagnostics_locked()

    def _publish_diagnostics_locked(self) -> None:
        now = time.monotonic()
        mon = self.monitor
        ages = tuple((f'{src}_silent_s', f'{now - mon.last_seen[src]:.3f}' if mon.started.get(src)
                      else 'not heard yet') for src in mon.watched)
        state = ('shutting down' if self.sequence_started.is_set() and not self.done.is_set()
                 else 'done' if self.done.is_set() else 'paused' if self.paused else 'supervising')
        tripped = sorted(k for k in mon.latched if not k.startswith(('stale_', 'soc_start')))
        level = r.Level.ERROR if tripped else (r.Level.WARN if mon.latched else r.Level.OK)
        limits = tuple((k, str(v)) for k, v in self.cfg.model_dump(mode='json', exclude={'actions'}).items())
        actions = tuple((f'action_{k}', str(v)) for k, v in self.cfg.actions.model_dump(mode='json').items())
        entries = (
            r.StatusEntry(level, f'{contract.SUPERVISOR_NODE}: limits',
                          f'{state}; latched: {", ".join(sorted(mon.latched)) or "none"}', 'hail_supervisor',
                          (('state', state), ('latched', ','.join(sorted(mon.latched))),
                           ('reason', self.sequence_reason)) + limits + actions),
            r.StatusEntry(r.Level.OK if not any(k.startswith(('stale_', 'lost_')) for k in mon.latched)
                          else r.Level.WARN, f'{contract.SUPERVISOR_NODE}: links',
                          'watched sources', 'hail_supervisor', ages),
        )
        self.diagnostics.publish(r.DiagnosticsReport(self.node.get_clock().now().nanoseconds, entries))

    # -- the shutdown sequence -------------------------------------------------------------------
    def _start_sequence(self, reason: str, failed: bool) -> None:
        if self.sequence_started.is_set():
            return
        self.sequence_reason = reason
        self.sequence_started.set()
        self.exit_code = EXIT_FAILED if failed else EXIT_COMPLETE
        threading.Thread(target=self._sequence, args=(reason, failed), daemon=True).start()

    def _client(self, srv_type, name: str):
        cli = self._clients.get(name)
        if cli is None:
            cli = self._clients[name] = self.ops.create_client(srv_type, name, callback_group=self.group)
        return cli

    def _call(self, srv_type, name: str, request):
        """Blocking service call from a sequence or service thread (the executor completes the
        future)."""
        cli = self._client(srv_type, name)
        full = self.ops.resolve_service_name(name)
        if not cli.wait_for_service(timeout_sec=self.timeout):
            return None, f'{full} not available'
        fut = cli.call_async(request)
        done = threading.Event()
        fut.add_done_callback(lambda _f: done.set())
        if not done.wait(self.timeout):
            cli.remove_pending_request(fut)
            return None, f'{full}: no reply within {self.timeout} s'
        return fut.result(), ''

    def _bridge_safe(self) -> tuple[bool, str]:
        from lifecycle_msgs.msg import State, Transition
        from lifecycle_msgs.srv import ChangeState, GetState
        if not self.bridge_node:
            return True, 'no bridge in this trial'
        if self.bridge_state in ('shuttingdown', 'finalized'):  # its process ends: nothing to ask
            return self._bridge_said(f'bridge {self.bridge_state} by a lifecycle shutdown, process ending')
        st, err = self._call(GetState, contract.BRIDGE_GET_STATE, GetState.Request())
        if st is None:
            return False, f'bridge state unknown ({err})'
        state = st.current_state.id
        if state != State.PRIMARY_STATE_ACTIVE:
            return self._bridge_said(f'bridge already {st.current_state.label}')
        with self.data_lock:
            before = self.bridge_safe[0] if self.bridge_safe else -1
        res, err = self._call(ChangeState, contract.BRIDGE_CHANGE_STATE,
                              ChangeState.Request(transition=Transition(id=Transition.TRANSITION_DEACTIVATE)))
        if res is None or not res.success:
            return False, f'deactivate failed ({err or "refused"})'
        # the bridge publishes what it read back before it answers; the status may come later,
        # after an older one (a trip's) still in flight on the same writer: take the newest
        deadline, newer = time.monotonic() + self.timeout, None
        while time.monotonic() < deadline:
            with self.data_lock:
                said = self.bridge_safe
            if said is not None and said[0] > before and newer is None:
                newer = said
                deadline = min(deadline, time.monotonic() + 0.3)   # then settle on the newest
            time.sleep(0.02)
        if newer is not None:
            return said[1], f'bridge deactivated: {said[2]}'
        return False, (f'bridge deactivated, but it reported no safe state within {self.timeout:g} s: '
                       'safe state NOT confirmed')

    def _bridge_said(self, what: str) -> tuple[bool, str]:
        """The bridge's last safe-state status after ``what`` (a bridge that did not go through
        the sequence's deactivation): safe only if it confirmed one. It published it as it left
        active, on another topic than its transition event: give it a moment to arrive."""
        end = time.monotonic() + min(self.timeout, 2.0)
        while True:
            with self.data_lock:
                said = self.bridge_safe
            if said is not None or time.monotonic() > end:
                break
            time.sleep(0.02)
        if said is None:
            return False, f'{what}; it reported no safe state: safe state NOT confirmed'
        return said[1], f'{what}: {said[2]}'

    def _sequence(self, reason: str, failed: bool) -> None:
        from std_srvs.srv import Trigger
        level = r.Level.ERROR if failed else r.Level.OK
        self._event('shutdown.begin', level, reason, (('outcome', 'failed' if failed else 'complete'),))
        ok, msg = self._bridge_safe()
        self._event('shutdown.bridge', r.Level.OK if ok else r.Level.ERROR, msg)
        if self.sim_finished:
            self._event('shutdown.sim', r.Level.OK, 'the sim had already finished')
        else:
            res, err = self._call(Trigger, contract.SERVICES['stop'].name, Trigger.Request())
            self._event('shutdown.sim', r.Level.OK if res else r.Level.WARN,
                        res.message if res else f'sim not reachable ({err})')
        outcome = 'failed' if failed else 'complete'
        if failed and self.bridge_trip_text and self.bridge_trip_text not in reason:
            # the feedback says only the trip's health code; the bridge's own reason (its
            # diagnostics, published at the trip) names the value and the limit
            reason = f'{reason} ({self.bridge_trip_text})'
        self._event('shutdown.bag', level, f'closing the bag; trial {outcome}: {reason}',
                    (('outcome', outcome), ('reason', reason)))
        self.events.publisher.wait_for_all_acked(self.rclpy.duration.Duration(seconds=2.0))
        res, err = self._call(Trigger, contract.SERVICES['close_bag'].name, Trigger.Request())
        print(f'HAIL_SUPERVISOR_DONE outcome={"failed" if failed else "complete"} reason={reason!r} '
              f'bag={"closed" if res else err}', flush=True)
        self.done.set()

    def spin(self) -> None:
        from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
        data = SingleThreadedExecutor()
        data.add_node(self.node)
        ops = MultiThreadedExecutor(num_threads=2)
        ops.add_node(self.ops)
        stop = threading.Event()

        def spin_ops():
            from hail_msgs_py.ros import shutdown_exceptions
            try:
                while not stop.is_set():
                    ops.spin_once(timeout_sec=0.05)
            except shutdown_exceptions():
                pass
        ops_thread = threading.Thread(target=spin_ops, name='supervisor-ops', daemon=True)
        ops_thread.start()
        try:
            while not self.done.is_set():
                data.spin_once(timeout_sec=0.1)
        finally:
            # out of both executors before anything is destroyed
            stop.set()
            ops_thread.join(5.0)
            ops.shutdown(timeout_sec=1.0)
            data.shutdown(timeout_sec=1.0)
            self.ops.destroy_node()

    def on_interrupt(self) -> int:
        return self.exit_code if self.done.is_set() else EXIT_FAILED


def main(argv=None) -> int:
    from hail_msgs_py.lifeline import die_with_parent
    die_with_parent()  # SIGTERM when `hail trial` ends, however: it exits
    return run_node('hail_supervisor', __doc__.split('\n')[0], PARAMETERS, Supervisor, argv)


if __name__ == '__main__':
    sys.exit(main())
