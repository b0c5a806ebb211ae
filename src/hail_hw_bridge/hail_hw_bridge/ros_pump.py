"""A dedicated thread that takes the demand messages off one subscription (rclpy, no executor).

The rclpy executor costs a few hundred microseconds of Python per callback (it rebuilds its wait
set over every entity of the node: lifecycle and parameter services, timers). At 1 kHz that, plus
the instrument round trip, does not fit a period on a shared 2-core host. The pump waits on a wait
set holding only the demand subscription and a guard condition (stop, SIGINT/SIGTERM), takes every
pending message in order and hands the decoded record to the callback. The executor keeps the
lifecycle services and the slow timers. The subscription belongs to the bridge's own node (so
`ros2 node info /hail_bridge` lists it) but sits in a callback group that no executor may run
(:class:`PumpOnly`): the executor leaves it out of its wait set and never takes a message from
it, so every message is taken here, once.
"""

from __future__ import annotations

import threading
import time


def _pump_only_group():
    from rclpy.callback_groups import CallbackGroup

    class PumpOnly(CallbackGroup):
        """Entities an executor must never wait on nor run: served by a DemandPump's thread."""

        def can_execute(self, entity):
            return False

        def beginning_execution(self, entity):
            return False

        def ending_execution(self, entity):
            pass

    return PumpOnly()


class DemandPump:
    def __init__(self, node, topic_key: str, callback, on_error=None, *, idle=None,
                 idle_period_s: float = 0.01, realtime_priority: int = 0, decode_raw=None):
        from hail_msgs_py import contract, convert
        from hail_msgs_py.ros import qos_profile
        from rclpy.guard_condition import GuardCondition
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
        from rclpy.signals import SignalHandlerGuardCondition

        self._rclpy = _rclpy
        self.spec = contract.TOPICS[topic_key]
        self._convert = convert
        self.node = node
        self.callback = callback
        self.on_error = on_error
        self.decode_raw = decode_raw        # bytes -> record (fast path), else convert.from_msg
        self.idle = idle                    # called at least every idle_period_s (the watchdog)
        self.idle_period_ns = int(idle_period_s * 1e9)
        self.executor_callbacks = 0   # an executor ran the subscription: never (tests check it)
        self.sub = node.create_subscription(convert.message_class(self.spec), self.spec.name,
                                            self._executor_took, qos_profile(self.spec.qos),
                                            callback_group=_pump_only_group())
        self._wake = GuardCondition(None, None, context=node.context)
        self._sig = SignalHandlerGuardCondition(context=node.context)
        self._ws = _rclpy.WaitSet(1, 2, 0, 0, 0, 0, node.context.handle)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name='hail-bridge-demand-pump',
                                       daemon=True)
        self.taken = 0
        self.error: BaseException | None = None
        self.realtime_priority = realtime_priority
        self.realtime: dict = {}
        self._started = threading.Event()

    def _executor_took(self, _msg) -> None:
        self.executor_callbacks += 1

    def start(self) -> 'DemandPump':
        self.thread.start()
        self._started.wait(5)
        return self

    def _run(self) -> None:
        try:                            # an OS-level thread name: per-thread CPU in /proc, top -H
            import ctypes
            ctypes.CDLL(None).prctl(15, b'hail-pump', 0, 0, 0)   # PR_SET_NAME
        except Exception:  # noqa: BLE001
            pass
        if self.realtime_priority > 0:   # this thread only (Linux: per-thread scheduling)
            from hail_msgs_py.realtime import request_realtime
            self.realtime = request_realtime(self.realtime_priority, lock_memory=False,
                                             freeze_gc=False)
        self._started.set()
        import os
        prof_path = os.environ.get('HAIL_BRIDGE_PROFILE')   # diagnostics: cProfile this thread
        if not prof_path:
            return self._loop()
        import cProfile
        prof = cProfile.Profile(time.thread_time)     # CPU of this thread, not wall time
        try:
            prof.runcall(self._loop)
        finally:
            prof.dump_stats(prof_path)

    def _loop(self) -> None:
        ws = self._ws
        sub, spec, from_msg = self.sub, self.spec, self._convert.from_msg
        msg_type = sub.msg_type
        raw = self.decode_raw is not None
        decode = self.decode_raw if raw else (lambda m: from_msg(spec, m))
        idle, period = self.idle, self.idle_period_ns
        next_idle = time.monotonic_ns() + period
        try:
            while not self._stop.is_set():
                with sub.handle, self._wake.handle, self._sig.handle:
                    ws.clear_entities()
                    ws.add_subscription(sub.handle)
                    ws.add_guard_condition(self._wake.handle)
                    ws.add_guard_condition(self._sig.handle)
                    ws.wait(max(0, next_idle - time.monotonic_ns()))
                    if self._sig.handle.pointer in ws.get_ready_entities('guard_condition'):
                        return
                    while not self._stop.is_set():
                        info = sub.handle.take_message(msg_type, raw)
                        if info is None:
                            break
                        self.taken += 1
                        self.callback(decode(info[0]))
                now = time.monotonic_ns()
                if idle is not None and now >= next_idle:
                    next_idle = now + period
                    idle()
        except BaseException as exc:  # noqa: BLE001 - reported to the node, which goes safe
            if self._stop.is_set() or not self.node.context.ok():
                return  # SIGINT/SIGTERM or shutdown invalidated the handles: a normal end
            self.error = exc
            if self.on_error is not None:
                self.on_error(exc)

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        try:
            self._wake.trigger()
        except Exception:  # noqa: BLE001
            pass
        if self.thread.is_alive() and threading.current_thread() is not self.thread:
            self.thread.join(timeout)

    def destroy(self) -> None:
        self.stop()
        for x in (self._sig, self._wake):
            try:
                x.destroy()
            except Exception:  # noqa: BLE001
                pass
        try:
            self.node.destroy_subscription(self.sub)
        except Exception:  # noqa: BLE001
            pass
