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
            convert.message_class(self.spec), self.spec.name, qos_profile(self.spec.qos))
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
    except shutdown_exceptions():
        handler = getattr(obj, 'on_interrupt', None)
        code = handler() if handler else 3
    except Exception as e:  # noqa: BLE001 - named on stderr, non-zero exit
        print(f'{prog}: {type(e).__name__}: {e}', file=sys.stderr, flush=True)
        code = 2 if obj is None else 3
    finally:
        if obj is not None:
            obj.node.destroy_node()
        rclpy.try_shutdown()
    return code
