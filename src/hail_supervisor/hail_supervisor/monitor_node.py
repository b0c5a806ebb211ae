"""`hail monitor` and `hail command`: watch and operate a running trial over DDS.

    hail monitor [--format live|json] [--rate HZ] [--duration S] [--exit-on-end] [--domain N] [--namespace NS]
    hail command pause|resume|snapshot|safe-stop [--timeout S] [--domain N] [--namespace NS]

The monitor is an ordinary ROS node (one per process, its name made unique by the PID) in the
trial's namespace (`--namespace`, default /hail) and domain (`--domain`, default ROS_DOMAIN_ID or
0; `hail trial` prints both at its start) that
subscribes to the trial's telemetry, /diagnostics (its namespace's statuses only: the topic is
global, shared by every rig of the domain) and the supervisor's events (transient local,
so a monitor started mid-trial gets the history). Telemetry is read best-effort: a monitor on a
slow link must never hold up the trial's writers. It works from any process or machine on the
DDS domain (see docs/remote.md for machines other than this one). `--format live` (the default on
a terminal) redraws one fixed layout in place, keys p/r/s/X send operator commands; `--format
json` (the default otherwise) prints the same view as one JSON object per refresh.

Operator commands go to the supervisor (<ns>/supervisor/pause, /snapshot, /safe_stop), which
checks them against the trial's state, forwards them to the sim and records the request and the
sim's confirmation as events in the bag. The reply printed is the node's confirmation.
"""

from __future__ import annotations

import json
import os
import select
import sys
import threading
import time

from hail_msgs_py import contract

from .monitor import MonitorModel, render

# command -> (contract service key, SetBool data or None for a Trigger)
COMMANDS = {
    'pause': ('operator_pause', True),
    'resume': ('operator_pause', False),
    'snapshot': ('operator_snapshot', None),
    'safe-stop': ('safe_stop', None),
}
KEYS = {'p': 'pause', 'r': 'resume', 's': 'snapshot'}
EXIT_OK, EXIT_REFUSED, EXIT_NO_SUPERVISOR = 0, 1, 2


class OperatorClient:
    """Blocking operator commands; needs an executor spinning the node on another thread."""

    def __init__(self, node, domain: int | None = None):
        from std_srvs.srv import SetBool, Trigger
        self.node = node
        self.domain = domain_of(domain)
        self.types = {'operator_pause': SetBool, 'operator_snapshot': Trigger, 'safe_stop': Trigger}
        self.clients = {k: node.create_client(t, contract.SERVICES[k].name) for k, t in self.types.items()}

    def call(self, command: str, timeout_s: float = 5.0) -> tuple[bool | None, str, float]:
        """(success, the node's message, seconds to the confirmation); success None = no reply."""
        key, data = COMMANDS[command]
        cli = self.clients[key]
        t0 = time.monotonic()
        if not cli.wait_for_service(timeout_sec=timeout_s):
            return None, f'no supervisor offers {cli.service_name} (is a trial running in ROS domain ' \
                         f'{self.domain}, namespace {self.node.get_namespace()}? `hail trial` prints ' \
                         'both: --domain N --namespace NS)', time.monotonic() - t0
        req = self.types[key].Request()
        if data is not None:
            req.data = data
        fut = cli.call_async(req)
        done = threading.Event()
        fut.add_done_callback(lambda _f: done.set())
        if not done.wait(timeout_s):
            cli.remove_pending_request(fut)
            msg = f'{cli.service_name}: no reply within {timeout_s:g} s'
            return None, msg, time.monotonic() - t0
        res = fut.result()
        return bool(res.success), res.message, time.monotonic() - t0


class BackgroundNode:
    """A node spun by a background executor thread (so the main thread can draw or wait)."""

    def __init__(self, name: str, namespace: str = contract.DEFAULT_NAMESPACE, domain: int | None = None):
        from hail_msgs_py.ros import init
        self.rclpy = init([sys.argv[0]], domain_id=domain)
        from rclpy.executors import MultiThreadedExecutor
        # in the trial's namespace: the contract's relative names resolve there
        self.node = self.rclpy.create_node(f'{name}_{os.getpid()}', namespace=namespace)
        self.executor = MultiThreadedExecutor(num_threads=2)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.stopping = threading.Event()

    def _spin(self) -> None:
        from hail_msgs_py.ros import shutdown_exceptions
        try:
            while not self.stopping.is_set() and self.rclpy.ok():
                self.executor.spin_once(timeout_sec=0.05)
        except shutdown_exceptions():
            pass

    def start(self) -> 'BackgroundNode':
        self.thread.start()
        return self

    def ok(self) -> bool:
        return self.rclpy.ok()

    def close(self) -> None:
        # the spinning thread must be out of the executor before anything is destroyed
        # (destroying under a waiting executor aborts the process in rclpy's C++ layer)
        self.stopping.set()
        if self.thread.is_alive():
            self.thread.join(5.0)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.rclpy.try_shutdown()


def subscribe_model(node, model: MonitorModel, lock: threading.Lock) -> list:
    from hail_msgs_py.contract import QosSpec
    from hail_msgs_py.ros import create_record_subscription, qos_profile

    def locked(fn):
        def cb(rec):
            with lock:
                fn(rec)
        return cb

    best_effort = qos_profile(QosSpec(reliable=False, transient_local=False, depth=10))
    subs = []
    for key in ('sim_pack_state', 'twin_pack_state', 'test_pack_state', 'logger_pack_state'):
        subs.append(create_record_subscription(node, key, locked(model.on_pack_state), qos=best_effort))
    subs.append(create_record_subscription(node, 'drive_state', locked(model.on_drive), qos=best_effort))
    subs.append(create_record_subscription(node, 'test_pack_temperature', locked(model.on_temperature),
                                           qos=best_effort))
    subs.append(create_record_subscription(node, 'diagnostics', locked(model.on_diagnostics)))
    subs.append(create_record_subscription(node, 'events', locked(model.on_events)))
    return subs


class _Keys:
    """Single keys from a terminal (cbreak mode, restored on exit)."""

    def __init__(self):
        import termios
        import tty
        self.fd = sys.stdin.fileno()
        self.saved = termios.tcgetattr(self.fd)
        tty.setcbreak(self.fd)

    def get(self, timeout_s: float) -> str:
        ready, _, _ = select.select([self.fd], [], [], timeout_s)
        return os.read(self.fd, 1).decode(errors='replace') if ready else ''

    def close(self) -> None:
        import termios
        termios.tcsetattr(self.fd, termios.TCSADRAIN, self.saved)


def domain_of(domain: int | None) -> int:
    """The domain a node of this process joins: ``domain``, else ROS_DOMAIN_ID, else 0."""
    if domain is not None:
        return domain
    value = os.environ.get('ROS_DOMAIN_ID', '').strip()
    return int(value) if value.isdigit() else 0


def _graph_options(args) -> tuple[str, int | None]:
    """--namespace and --domain, checked before any DDS: a bad one is named, exit code 2 (usage)."""
    from hail_msgs_py.contract import validate_namespace
    from hail_msgs_py.env import check_domain_id
    try:
        ns = validate_namespace(args.namespace)
        domain = None if args.domain is None else check_domain_id(args.domain)
    except ValueError as e:
        print(f'hail {args.cmd}: {e}', file=sys.stderr)
        raise SystemExit(2) from None
    return ns, domain


def run_monitor(args, t0: float) -> int:
    fmt = args.format or ('live' if sys.stdout.isatty() else 'json')
    namespace, dom = _graph_options(args)
    model = MonitorModel(started_at=t0, namespace=namespace)
    lock = threading.Lock()
    graph = BackgroundNode('hail_monitor', namespace, dom)
    subscribe_model(graph.node, model, lock)
    operator = OperatorClient(graph.node, dom)
    graph.start()
    domain = str(domain_of(dom))
    period = 1.0 / args.rate
    end = t0 + args.duration if args.duration else None
    ended_at = None

    def finished() -> bool:
        nonlocal ended_at
        if end is not None and time.monotonic() >= end:
            return True
        if args.exit_on_end:
            with lock:
                if ended_at is None and model.trial_ended():
                    ended_at = time.monotonic()
            # a last moment for the final events and diagnostics to arrive
            return ended_at is not None and time.monotonic() - ended_at > 1.0
        return False

    def command(name: str) -> None:
        def work():
            ok, msg, dt = operator.call(name)
            with lock:
                model.note_command(name, bool(ok), msg, dt)
        threading.Thread(target=work, daemon=True).start()

    try:
        if fmt == 'json':
            next_t = time.monotonic()
            while graph.ok() and not finished():
                with lock:
                    line = json.dumps(model.view(), allow_nan=False, default=str)
                print(line, flush=True)
                next_t += period
                time.sleep(max(0.0, next_t - time.monotonic()))
        else:
            from rich.console import Console
            from rich.live import Live
            keys = _Keys() if sys.stdin.isatty() else None
            confirm = False
            try:
                with Live(console=Console(), auto_refresh=False, screen=True) as live:
                    while graph.ok() and not finished():
                        with lock:
                            view = model.view()
                        if confirm:
                            view['alarms'].insert(0, 'safe stop: press y to confirm, any other key cancels')
                        live.update(render(view, domain, keys=keys is not None, namespace=namespace),
                                    refresh=True)
                        k = keys.get(period) if keys else (time.sleep(period) or '')
                        if confirm:
                            confirm = False
                            if k == 'y':
                                command('safe-stop')
                        elif k == 'q':
                            break
                        elif k == 'X':
                            confirm = True
                        elif k in KEYS:
                            command(KEYS[k])
            finally:
                if keys:
                    keys.close()
    except KeyboardInterrupt:
        pass
    finally:
        graph.close()
    return EXIT_OK


def run_command(args) -> int:
    namespace, dom = _graph_options(args)
    graph = BackgroundNode('hail_command', namespace, dom).start()
    try:
        ok, msg, dt = OperatorClient(graph.node, dom).call(args.command, args.timeout)
    finally:
        graph.close()
    outcome = 'ok' if ok else 'refused' if ok is False else 'no reply'
    print(json.dumps({'command': args.command, 'ok': ok, 'message': msg, 'latency_ms': round(dt * 1e3, 1)})
          if args.json else f'{args.command}: {outcome}: {msg}')
    return EXIT_OK if ok else (EXIT_REFUSED if ok is False else EXIT_NO_SUPERVISOR)


def _graph_arguments(p) -> None:
    p.add_argument('--domain', type=int, default=None, metavar='N',
                   help="the trial's ROS_DOMAIN_ID (default: ROS_DOMAIN_ID, else 0; hail trial prints it)")
    p.add_argument('--namespace', default=contract.DEFAULT_NAMESPACE,
                   help=f"the trial's namespace (default {contract.DEFAULT_NAMESPACE})")


def add_arguments(sub) -> None:
    m = sub.add_parser('monitor', help='live view of a running trial (any machine on the DDS domain)')
    _graph_arguments(m)
    m.add_argument('--format', choices=['live', 'json'], help='default: live on a terminal, else json')
    m.add_argument('--rate', type=float, default=4.0, help='refreshes per second (default 4)')
    m.add_argument('--duration', type=float, default=0.0, help='exit after S wall seconds (0 = run on)')
    m.add_argument('--exit-on-end', action='store_true', help='exit when the trial has ended')
    c = sub.add_parser('command', help='operator command to a running trial, confirmed by the node')
    c.add_argument('command', choices=list(COMMANDS))
    c.add_argument('--timeout', type=float, default=5.0, help='seconds to wait for the node (default 5)')
    c.add_argument('--json', action='store_true', help='print the reply as JSON')
    _graph_arguments(c)


def main(argv=None) -> int:
    """`ros2 run hail_supervisor monitor [options]`: the same as `hail monitor [options]`."""
    import argparse
    t0 = time.monotonic()
    ap = argparse.ArgumentParser(prog='monitor', description='live view of a running HAIL trial')
    add_arguments(ap.add_subparsers(dest='cmd', required=True))
    return run_monitor(ap.parse_args(['monitor', *(sys.argv[1:] if argv is None else argv)]), t0)


if __name__ == '__main__':
    sys.exit(main())
