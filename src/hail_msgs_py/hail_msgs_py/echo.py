"""hail-echo: print HAIL topics as JSON lines (the PyPI wheels have no `ros2 topic echo`).

    hail-echo                       # every contract topic
    hail-echo pack_feedback events  # by contract key or ROS name
    hail-echo --count 10 drive_state
    hail-echo sim_pack_state --ros-args -r __ns:=/rig2   # another trial namespace (default /hail)

Each line: {"topic": "/hail/...", "record": {...}} with the fully qualified topic name and the plain
record (SI units, + = discharge).
"""

from __future__ import annotations

import argparse
import json
import sys

from .contract import DEFAULT_NAMESPACE, TOPICS


def _resolve(names: list[str], namespace: str = DEFAULT_NAMESPACE) -> list[str]:
    """Contract keys of ``names``: keys, contract names or fully qualified names in ``namespace``."""
    by_name = {t.name: k for k, t in TOPICS.items()}
    by_name.update({t.full_name(namespace): k for k, t in TOPICS.items()})
    keys = []
    for n in names or list(TOPICS):
        if n in TOPICS:
            keys.append(n)
        elif n in by_name:
            keys.append(by_name[n])
        else:
            raise SystemExit(f'hail-echo: unknown topic {n!r}; known: {", ".join(TOPICS)}')
    return keys


def main(argv: list[str] | None = None) -> int:
    from .ros import create_record_subscription, ended_by_signal, init
    rclpy = init(argv if argv is None else ['hail-echo', *argv])
    from rclpy.utilities import remove_ros_args
    args_in = remove_ros_args(sys.argv if argv is None else ['hail-echo', *argv])[1:]
    parser = argparse.ArgumentParser(prog='hail-echo', description=__doc__.split('\n')[0])
    parser.add_argument('topics', nargs='*', help='contract keys or ROS names (default: all)')
    parser.add_argument('--count', type=int, default=0, help='exit after N messages (0 = run on)')
    try:
        args = parser.parse_args(args_in)
    except SystemExit:
        rclpy.try_shutdown()
        raise
    from .records import record_to_dict
    node = rclpy.create_node('hail_echo', namespace=DEFAULT_NAMESPACE)  # -r __ns:=NS moves it
    received = 0
    try:
        keys = _resolve(args.topics, node.get_namespace())
    except SystemExit:
        node.destroy_node()
        rclpy.try_shutdown()
        raise

    def make_cb(key):
        name = node.resolve_topic_name(TOPICS[key].name)

        def cb(record):
            nonlocal received
            received += 1
            sys.stdout.write(json.dumps({'topic': name, 'record': record_to_dict(record)}) + '\n')
            sys.stdout.flush()
            if args.count and received >= args.count:
                rclpy.try_shutdown()
        return cb

    subs = [create_record_subscription(node, k, make_cb(k)) for k in keys]
    try:
        rclpy.spin(node)
    except BaseException as exc:
        # a signal before spin() made its executor shuts the context down under it: spin raises
        # RCLError "the given context is not valid" (seen in CI), a clean exit all the same
        if not ended_by_signal(exc, node.context):
            raise
    finally:
        del subs
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
