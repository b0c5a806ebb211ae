"""rclpy helpers for the contract: QoS profiles, typed publishers/subscriptions, node start-up.

The only module of hail_msgs_py that imports rclpy.
"""

from __future__ import annotations

from typing import Callable

from .env import apply_ros_defaults
from .contract import QosSpec, TopicSpec, TOPICS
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
    """Publishes records on a contract topic (conversion to the message inside)."""

    def __init__(self, node, topic: str | TopicSpec):
        self.spec = _spec(topic)
        self.publisher = node.create_publisher(
            convert.message_class(self.spec), self.spec.name, qos_profile(self.spec.qos))
        self.count = 0  # messages published: the report compares them with the bag's

    def publish(self, record) -> None:
        self.publisher.publish(convert.to_msg(self.spec, record))
        self.count += 1

    def subscription_count(self) -> int:
        return self.publisher.get_subscription_count()


def create_record_subscription(node, topic: str | TopicSpec, callback: Callable, qos=None, **kwargs):
    """Subscribes to a contract topic; `callback` receives the decoded record. `qos` (a QoSProfile)
    overrides the contract's, e.g. best effort for a monitor that must not slow the writers."""
    spec = _spec(topic)
    return node.create_subscription(
        convert.message_class(spec), spec.name, lambda msg: callback(convert.from_msg(spec, msg)),
        qos if qos is not None else qos_profile(spec.qos), **kwargs)


def init(args=None, context=None):
    """rclpy.init after the safe environment defaults: every participant of this process is made
    after them (the only way HAIL code makes a context).

    For the global context, with rclpy's SIGINT and SIGTERM handlers: on either signal rclpy
    shuts the context down, so spin() returns or raises KeyboardInterrupt /
    ExternalShutdownException; nodes catch those (`SHUTDOWN_EXCEPTIONS`) and take their clean
    exit path. A given `context` (a helper inside a program with its own signal handling, e.g.
    the trial runner) gets no handlers.
    """
    apply_ros_defaults()
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    if context is None:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.ALL)
    else:
        rclpy.init(args=args, context=context, signal_handler_options=SignalHandlerOptions.NO)
    return rclpy


def shutdown_exceptions() -> tuple[type[BaseException], ...]:
    from rclpy.executors import ExternalShutdownException
    return (KeyboardInterrupt, ExternalShutdownException)


def parse_node_args(prog: str, description: str, parameters: dict[str, str], argv=None):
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
    epilog = 'ROS parameters (--ros-args -p name:=value, or --params-file file.yaml):\n' + '\n'.join(
        f'  {k:<24} {v}' for k, v in parameters.items())
    parser = argparse.ArgumentParser(prog=prog, description=description, epilog=epilog,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    return parser.parse_args(own), full


def run_node(prog: str, doc: str, parameters: dict[str, str], build, argv=None) -> int:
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
