"""rclpy helpers for the contract: QoS profiles, typed publishers/subscriptions, node start-up.

The only module of hail_msgs_py that imports rclpy.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Sequence

from .env import apply_ros_defaults
from .contract import NAMESPACE_KEY, QosSpec, TopicSpec, TOPICS
from . import convert


def qos_profile(spec: QosSpec):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=spec.depth,
        reliability=ReliabilityPolicy.RELIABLE if spec.reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if spec.transient_local
                    else DurabilityPolicy.VOLATILE))


def _spec(topic: str | TopicSpec) -> TopicSpec:
    return topic if isinstance(topic, TopicSpec) else TOPICS[topic]


class RecordPublisher:
    """Publishes records on a contract topic (conversion to the message inside). A relative
    contract name resolves in the node's namespace; ``topic_name`` is the fully qualified one.

    On /diagnostics every status gets the value ``namespace`` (contract.NAMESPACE_KEY), the
    node's namespace, unless it has one: rigs sharing a domain share /diagnostics, and each
    reader keeps its own rig's statuses by it."""

    def __init__(self, node, topic: str | TopicSpec):
        self.spec = _spec(topic)
        self.publisher = node.create_publisher(
            convert.message_class(self.spec), self.spec.name, qos_profile(self.spec.qos.for_writer()))
        self.topic_name = self.publisher.topic_name
        self.count = 0  # messages published: the report compares them with the bag's
        self._tag = ((NAMESPACE_KEY, node.get_namespace()),) if self.spec.key == 'diagnostics' else None

    def publish(self, record) -> None:
        if self._tag is not None:
            record = _tagged(record, self._tag)
        self.publisher.publish(convert.to_msg(self.spec, record))
        self.count += 1

    def subscription_count(self) -> int:
        return self.publisher.get_subscription_count()


# A publisher's running total in its node's diagnostics: ('published <topic>', count). The
# recorder drains until its bag holds each announced total (under load a reliable repair can come
# seconds after the last message: a quiet period alone once closed a bag 12 messages short).
PUBLISHED_PREFIX = 'published '


def published_values(pubs) -> tuple[tuple[str, str], ...]:
    """Diagnostics values announcing what these RecordPublishers have sent so far."""
    return tuple((f'{PUBLISHED_PREFIX}{p.topic_name}', str(p.count)) for p in pubs)


def announced_published(report) -> dict[str, int]:
    """The totals a DiagnosticsReport announces (topic -> count; the largest where several do)."""
    out: dict[str, int] = {}
    for e in report.entries:
        for k, v in e.values:
            if k.startswith(PUBLISHED_PREFIX) and v.isdigit():
                topic = k[len(PUBLISHED_PREFIX):]
                out[topic] = max(out.get(topic, 0), int(v))
    return out


def _tagged(report, tag):
    from dataclasses import replace
    return replace(report, entries=tuple(
        e if any(k == NAMESPACE_KEY for k, _ in e.values) else replace(e, values=tuple(e.values) + tag)
        for e in report.entries))


def create_record_subscription(node, topic: str | TopicSpec, callback: Callable, qos=None, **kwargs):
    """Subscribes to a contract topic; `callback` receives the decoded record. `qos` (a QoSProfile)
    overrides the contract's, e.g. best effort for a monitor that must not slow the writers. A
    relative contract name resolves in the node's namespace."""
    spec = _spec(topic)
    return node.create_subscription(
        convert.message_class(spec), spec.name, lambda msg: callback(convert.from_msg(spec, msg)),
        qos if qos is not None else qos_profile(spec.qos), **kwargs)


@dataclass(frozen=True)
class Param:
    """A node parameter, declared once: its default, what it means, its unit and range, and whether
    a change at run time is honoured (read_only: rclpy refuses a set, saying why)."""

    name: str
    default: Any
    description: str
    unit: str = ''
    read_only: bool = True
    min: float | None = None
    max: float | None = None

    def help(self) -> str:
        unit = f' [{self.unit}]' if self.unit else ''
        return f'{self.description}{unit} (default {self.default!r})'


def declare_parameters(node, params: Sequence[Param]) -> dict[str, Any]:
    """Declare ``params`` on ``node`` with their descriptors; returns {name: value}."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
    out = {}
    for p in params:
        d = ParameterDescriptor(description=p.help(), read_only=p.read_only)
        if p.min is not None or p.max is not None:
            lo = p.min if p.min is not None else -1e308
            hi = p.max if p.max is not None else 1e308
            if isinstance(p.default, int) and not isinstance(p.default, bool):
                d.integer_range = [IntegerRange(from_value=int(max(lo, -2**63)),
                                                to_value=int(min(hi, 2**63 - 1)))]
            elif isinstance(p.default, float):
                d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi))]
        out[p.name] = node.declare_parameter(p.name, p.default, d).value
    return out


def init(args=None, context=None, domain_id: int | None = None):
    """rclpy.init after the safe environment defaults: every participant of this process is made
    after them (the only way HAIL code makes a context).

    For the global context, with rclpy's SIGINT and SIGTERM handlers: on either signal rclpy
    shuts the context down, so spin() returns or raises KeyboardInterrupt /
    ExternalShutdownException; nodes catch those (`SHUTDOWN_EXCEPTIONS`) and take their clean
    exit path. A given `context` (a helper inside a program with its own signal handling, e.g.
    the trial runner) gets no handlers. `domain_id`: this context's ROS domain (None: the
    environment's ROS_DOMAIN_ID, else 0).
    """
    apply_ros_defaults()
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    if context is None:
        rclpy.init(args=args, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.ALL)
    else:
        rclpy.init(args=args, context=context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
    return rclpy


def refused_caller(node, service: str, supervised: bool = False) -> str:
    """Why a call of a supervised service (contract.ServiceSpec.supervised) must be refused now,
    or '' to serve it. In a trial (``supervised``: the node was started by `hail trial`, its
    ``supervised`` parameter) or while a trial's supervisor is on the graph (a node
    hail_supervisor in this node's namespace), every client of the service must be one of the
    trial's controllers (contract.TRIAL_CONTROLLERS, in the namespace): a request arrives only
    from a client the server has discovered, so a client beyond theirs (a `ros2 service call`,
    another rig's tool) shows in the count and the call is refused whoever made it. The
    parameter matters at the start: a sim that had discovered an outside client but not yet the
    supervisor's node name obeyed its sim/stop 24 ms into the run (seen in CI). Outside a trial
    (a sim or a recorder started alone, by hand or by a test) anyone may call."""
    from .contract import SUPERVISOR_NODE, TRIAL_CONTROLLERS
    ns = node.get_namespace()
    if not supervised and (SUPERVISOR_NODE, ns) not in node.get_node_names_and_namespaces():
        return ''
    full = node.resolve_service_name(service)
    ours = 0
    for name in TRIAL_CONTROLLERS:
        try:
            ours += any(n == full for n, _ in node.get_client_names_and_types_by_node(name, ns))
        except Exception:  # noqa: BLE001 - not on the graph (any more)
            pass
    others = node.count_clients(full) - ours
    if others > 0:
        return (f'refused: {full} answers only the trial\'s supervisor while it runs, and {others} '
                f'other client{"s are" if others > 1 else " is"} on the graph (use hail command, '
                f'which asks the supervisor)')
    return ''


def supervised_service(node, key: str, callback, supervised: bool = False):
    """The service callback for contract service ``key``: a supervised one refuses the call
    (success=false, the reason as message, a warning in the log) when refused_caller says so
    (``supervised``: the node runs in a trial; see refused_caller)."""
    import inspect

    from .contract import SERVICES
    spec = SERVICES[key]
    if not spec.supervised:
        return callback

    def refused(resp) -> bool:
        why = refused_caller(node, spec.name, supervised)
        if why:
            resp.success, resp.message = False, why
            node.get_logger().warning(why)
        return bool(why)

    if inspect.iscoroutinefunction(callback):
        async def serve_async(req, resp):
            return resp if refused(resp) else await callback(req, resp)
        return serve_async

    def serve(req, resp):
        return resp if refused(resp) else callback(req, resp)
    return serve


def check_namespace(node, manifest) -> None:
    """Warns when ``node`` runs in another namespace than its run manifest's (``ros.namespace``,
    where `hail trial` starts the nodes): started by hand without the same ``-r __ns:=``, it
    would not find the rest of its trial."""
    want = manifest.ros.namespace
    got = node.get_namespace()
    if got != want:
        node.get_logger().warning(
            f'this node runs in namespace {got}, its run manifest in {want}: the other nodes of the '
            f'run are found only in the same namespace (--ros-args -r __ns:={want})')


def shutdown_exceptions() -> tuple[type[BaseException], ...]:
    from rclpy.executors import ExternalShutdownException
    return (KeyboardInterrupt, ExternalShutdownException)


def ended_by_signal(exc: BaseException, context) -> bool:
    """Did SIGINT/SIGTERM cause exc? Either the shutdown exception itself, or whatever the next
    call on a context the signal had already shut down raised (RCLError "the given context is not
    valid" from a publish or a spin, seen in CI) rather than spin() returning."""
    return isinstance(exc, shutdown_exceptions()) or (context is not None and not context.ok())


def parse_node_args(prog: str, description: str, parameters, argv=None):
    """Command line of a HAIL node: --help documents its ROS parameters; other arguments after
    --ros-args go to rclpy. Returns (argparse namespace, full argv for rclpy.init).

    Runs before rclpy.init, so `<exe> --help` needs no ROS graph.
    """
    import argparse
    import sys
    full = list(sys.argv if argv is None else argv)
    own = []
    depth = 0
    for a in full[1:]:  # same split as rclpy.utilities.remove_ros_args, without importing rclpy
        if a == '--ros-args':
            depth = 1
        elif a == '--' and depth:
            depth = 0
        elif not depth:
            own.append(a)
    if not isinstance(parameters, dict):  # a sequence of Param
        parameters = {p.name: p.help() for p in parameters}
    epilog = 'ROS parameters (--ros-args -p name:=value, or --params-file file.yaml):\n' + '\n'.join(
        f'  {k:<24} {v}' for k, v in parameters.items())
    parser = argparse.ArgumentParser(prog=prog, description=description, epilog=epilog,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    return parser.parse_args(own), full


def run_node(prog: str, doc: str, parameters, build, argv=None) -> int:
    """The main() of a HAIL node process, one way for every node.

    `build(rclpy)` returns the node object: `.spin()`, `.exit_code`, `.node`, and optionally
    `.on_interrupt()` (SIGINT/SIGTERM arrived; returns the exit code to use). A failure while
    building (a bad trial, parameter or snapshot) is printed naming the problem, exit code 2; one
    while running, exit code 3.
    """
    import sys
    _, full = parse_node_args(prog, doc, parameters, argv)
    rclpy = init(full)
    obj = None
    code = 3
    try:
        obj = build(rclpy)
        obj.spin()
        code = obj.exit_code
    except (*shutdown_exceptions(), Exception) as e:  # noqa: BLE001 - named on stderr, non-zero exit
        handler = getattr(obj, 'on_interrupt', None)
        if ended_by_signal(e, obj.node.context if obj is not None else None):
            code = handler() if handler else 3
        else:
            print(f'{prog}: {type(e).__name__}: {e}', file=sys.stderr, flush=True)
            code = 2 if obj is None else 3
    finally:
        if obj is not None:
            obj.node.destroy_node()
        rclpy.try_shutdown()
    return code
