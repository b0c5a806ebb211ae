"""hail_recorder: records the HAIL topics into a crash-tolerant rosbag2 MCAP bag.

    ros2 run hail_supervisor recorder --ros-args -p bag_path:=out/trial_bag -p manifest:=<run>/manifest.json
    python -m hail_supervisor.recorder_node --ros-args -p bag_path:=out/bag -p segment_s:=5.0

Subscribes with the contract's QoS (raw CDR; only the pack state's stamp is decoded) to every
contract topic (or the keys in `topics`), stamps each message with the wall clock at receipt (the
bag's log time; use_sim_time does not change it), and writes zstd-compressed segments that close
every `segment_s` seconds (see bag.py), each topic with the QoS its publishers offer (the
contract's): a kill loses at most the open segment. Counts per topic go to /diagnostics once a
second, and the newest recorded pack-state stamp to recorder/progress every 20 ms (a lockstep
sim waits for it rather than outrun a starved recorder). The bag's custom data (metadata.yaml and
an MCAP metadata record `hail` in every file) carries the run manifest (`hail.manifest`), so a bag
has its own description; the time base of each topic's stamps (`hail.time.stamps`: sim, wall or
logger, as the contract says); and, from the first demand or pack state received, the wall time of
sim time 0 (`hail.time.sim_zero_wall_ns` = receipt time - stamp, late by the transport latency).
It is ready once its first diagnostics status (`hail_recorder: bag`, state recording) is out. The
recorder/close service (the last step of the supervisor's shutdown sequence) closes the bag and
ends the process, as SIGINT/SIGTERM do.

It records its own namespace's topics (/hail, or `-r __ns:=NS`) and the global /diagnostics and
/clock, under their fully qualified names (`/rig2/sim/pack_state`); the namespace goes into the
bag's metadata too (`hail.namespace`), for the report. In a domain shared with another rig the
global two carry both rigs' messages: a HAIL status names its namespace (contract.NAMESPACE_KEY).
"""

from __future__ import annotations

import json
import sys
import time
from importlib.metadata import PackageNotFoundError, version

import yaml

from hail_hw_bridge.cdr import decode_battery_loop
from hail_msgs_py import contract, convert
from hail_msgs_py import records as r
from hail_msgs_py.manifest import load_manifest
from hail_msgs_py.ros import (Param, RecordPublisher, check_namespace, declare_parameters, init,
                              parse_node_args, qos_profile, shutdown_exceptions)

from .bag import SegmentedBagWriter

PROGRESS_PERIOD_S = 0.02

_OWN = [k for k, t in contract.TOPICS.items() if t.publisher == contract.RECORDER_NODE]
PARAMETERS = (
    Param('bag_path', '', 'output bag directory, must not exist (required)'),
    Param('segment_s', 10.0, 'time between segment closes = the crash-loss bound', 's', min=0.1),
    Param('topics', [k for k in contract.TOPICS if k not in _OWN],
          "contract topic keys to record (default: all but the recorder's own)"),
    Param('manifest', '', 'the run manifest, stored in the bag metadata as hail.manifest ("" = none)'),
    Param('custom_data_file', '', 'YAML mapping stored in the bag metadata besides the manifest ("" = none)'),
)


def software_version() -> str:
    try:
        return version('hail_supervisor')
    except PackageNotFoundError:
        return 'unknown'


def load_custom_data(path: str) -> dict[str, str]:
    """Mapping from a YAML file; nested values are stored as YAML text."""
    if not path:
        return {}
    with open(path, encoding='utf-8') as f:
        data = yaml.safe_load(f)
    if not isinstance(data, dict):
        raise ValueError(f'custom_data_file {path}: expected a mapping at the top level')
    return {str(k): v if isinstance(v, str) else yaml.safe_dump(v, sort_keys=False) for k, v in data.items()}


def main(argv=None) -> int:
    _, full = parse_node_args('recorder', __doc__.split('\n')[0], PARAMETERS, argv)
    rclpy = init(full)
    from rclpy.node import Node

    node = Node(contract.RECORDER_NODE, namespace=contract.DEFAULT_NAMESPACE)
    p = declare_parameters(node, PARAMETERS)
    bag_path, segment_s, keys = p['bag_path'], p['segment_s'], list(p['topics'])
    log = node.get_logger()
    writer = None
    try:
        if not bag_path:
            raise ValueError('parameter bag_path is required')
        unknown = [k for k in keys if k not in contract.TOPICS]
        if unknown:
            raise ValueError(f'unknown topic keys in parameter topics: {unknown}')
        names = {k: node.resolve_topic_name(contract.TOPICS[k].name) for k in keys}  # fully qualified
        custom = {'hail.software_version': software_version(),
                  'hail.namespace': node.get_namespace(),
                  'hail.recorded_topics': ','.join(names.values()),
                  'hail.time.log_time': 'wall',
                  'hail.time.stamps': json.dumps({names[k]: contract.STAMP_BASE[k] for k in keys})}
        if p['manifest']:  # validated: a bag never carries a manifest that does not load
            manifest = load_manifest(p['manifest'])
            check_namespace(node, manifest)
            custom['hail.manifest'] = manifest.model_dump_json()
        custom.update(load_custom_data(p['custom_data_file']))
        writer = SegmentedBagWriter(bag_path, segment_s=segment_s, custom_data=custom)
    except (ValueError, OSError) as e:
        log.fatal(f'recorder not started: {e}')
        node.destroy_node()
        rclpy.try_shutdown()
        return 2

    received = {k: 0 for k in keys}
    sim_zero = []  # the wall time of sim time 0, from the first demand or pack state
    closed_reported = [0]
    # the newest pack-state stamp written, for the lockstep sim's pacing (recorder/progress)
    newest_state_ns, published_ns = [-1], [-1]

    def make_cb(key):
        name = names[key]
        is_state = key == 'sim_pack_state'
        maps_time = key in ('sim_pack_state', 'pack_current_demand')

        def cb(raw: bytes):
            now = time.time_ns()
            writer.write(name, now, raw)
            received[key] += 1
            if is_state:
                newest_state_ns[0] = max(newest_state_ns[0], decode_battery_loop(raw)[0])
            if maps_time and not sim_zero:
                sim_zero.append(now - decode_battery_loop(raw)[0])
                writer.set_custom_data('hail.time.sim_zero_wall_ns', str(sim_zero[0]))
            if writer.segments_closed != closed_reported[0]:
                closed_reported[0] = writer.segments_closed
                log.info(f'segment {closed_reported[0]} closed: {sum(received.values())} messages so far')
        return cb

    subs = []
    for k in keys:
        spec = contract.TOPICS[k]
        writer.add_topic(names[k], spec.msg_type, spec.qos)
        # a deep reader queue: a burst while a segment closes must wait, not be dropped
        qos = qos_profile(contract.QosSpec(spec.qos.reliable, spec.qos.transient_local,
                                           max(spec.qos.depth, 2000)))
        subs.append(node.create_subscription(convert.message_class(spec), spec.name, make_cb(k), qos,
                                             raw=True))
    diag = RecordPublisher(node, 'diagnostics')
    progress = RecordPublisher(node, 'recorder_progress')

    def publish_progress():
        if newest_state_ns[0] != published_ns[0]:
            published_ns[0] = newest_state_ns[0]
            progress.publish(r.ClockTick(newest_state_ns[0]))

    node.create_timer(PROGRESS_PERIOD_S, publish_progress)

    def publish_diagnostics():
        entry = r.StatusEntry(r.Level.OK, f'{contract.RECORDER_NODE}: bag', f'recording to {bag_path}',
                              'rosbags-mcap',
                              tuple((names[k], str(n)) for k, n in received.items())
                              + (('segments_closed', str(writer.segments_closed)),))
        diag.publish(r.DiagnosticsReport(time.time_ns(), (entry,)))

    node.create_timer(1.0 / contract.DIAGNOSTICS_RATE_HZ, publish_diagnostics)
    publish_diagnostics()  # at once: it tells the trial runner the bag is open (transient local)
    closing = []

    def on_close(req, resp):
        closing.append(True)
        resp.success, resp.message = True, f'closing {bag_path}'
        return resp

    from std_srvs.srv import Trigger
    node.create_service(Trigger, contract.SERVICES['close_bag'].name, on_close)
    log.info(f'recording {len(keys)} topics to {bag_path} (segments every {segment_s} s)')
    from rclpy.executors import SingleThreadedExecutor
    executor = SingleThreadedExecutor()  # one executor for the whole run: no per-spin set-up
    executor.add_node(node)
    try:
        while not closing:
            executor.spin_once(timeout_sec=0.1)
        # drain what is still queued before closing, so the last exchanges and events are in the
        # bag: until nothing arrived for 0.3 s (at most 5 s)
        deadline = time.monotonic() + 5.0
        quiet_since, seen = time.monotonic(), -1
        while time.monotonic() < deadline and time.monotonic() - quiet_since < 0.3:
            executor.spin_once(timeout_sec=0.05)
            total = sum(received.values())
            if total != seen:
                seen, quiet_since = total, time.monotonic()
    except shutdown_exceptions():
        pass
    finally:
        writer.close()
        print(f'bag closed: {bag_path}, {sum(writer.counts.values())} messages, '
              f'{writer.segments_closed} segments', flush=True)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
