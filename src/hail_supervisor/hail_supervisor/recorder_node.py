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

A full disk: once a second it checks the free space where the bag is; below `min_free_mb` it
closes the open segment (all recorded so far is readable), publishes an ERROR status
`hail_recorder: disk` naming the reason and asks the supervisor for a safe stop
(supervisor/safe_stop), once; the margin leaves room for the shutdown's own messages, run.json
and the report. Should a write fail anyway (ENOSPC), the segment is discarded, never half-listed
(bag.py), the messages are counted as lost and it goes on recording what it can.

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
from hail_msgs_py.ros import (Param, RecordPublisher, announced_published, check_namespace,
                              declare_parameters, init, parse_node_args, qos_profile,
                              shutdown_exceptions, supervised_service)

from .bag import MIN_FREE_BYTES, SegmentedBagWriter, free_bytes

PROGRESS_PERIOD_S = 0.02

_OWN = [k for k, t in contract.TOPICS.items() if t.publisher == contract.RECORDER_NODE]
PARAMETERS = (
    Param('bag_path', '', 'output bag directory, must not exist unless append (required)'),
    Param('append', False, "continue the bag at bag_path (hail trial --resume): its segments stay, new "
          "ones are added beside them"),
    Param('segment_s', 10.0, 'time between segment closes = the crash-loss bound', 's', min=0.1),
    Param('topics', [k for k in contract.TOPICS if k not in _OWN],
          "contract topic keys to record (default: all but the recorder's own)"),
    Param('supervised', False, "started by hail trial: recorder/close answers only the trial's supervisor "
          "and runner from the first moment (false: anyone, unless a supervisor is on the graph)"),
    Param('manifest', '', 'the run manifest, stored in the bag metadata as hail.manifest ("" = none)'),
    Param('custom_data_file', '', 'YAML mapping stored in the bag metadata besides the manifest ("" = none)'),
    Param('min_free_mb', MIN_FREE_BYTES / 1e6, 'free disk space below which it closes the segment and '
          'asks the supervisor for a safe stop (0 = never)', 'MB', min=0.0),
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
    from hail_msgs_py.lifeline import die_with_parent
    die_with_parent()  # SIGTERM when `hail trial` ends, however: the bag is closed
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
        writer = SegmentedBagWriter(bag_path, segment_s=segment_s, custom_data=custom, append=p['append'])
    except (ValueError, OSError) as e:
        log.fatal(f'recorder not started: {e}')
        node.destroy_node()
        rclpy.try_shutdown()
        return 2

    received = {k: 0 for k in keys}
    # the wall time of sim time 0, from the first demand or pack state (a continued bag keeps its
    # first attempt's)
    zero = writer.custom_data.get('hail.time.sim_zero_wall_ns')
    sim_zero = [int(zero)] if zero else []
    closed_reported = [0]
    # the newest pack-state stamp written, for the lockstep sim's pacing (recorder/progress)
    newest_state_ns, published_ns = [-1], [-1]

    # what the run's publishers say they sent (their diagnostics' running totals), per topic
    # recorded: the drain before closing waits until the bag holds as much
    recorded_names = set(names.values())
    announced: dict[str, int] = {}

    def note_announced(raw: bytes) -> None:
        from rclpy.serialization import deserialize_message
        msg = deserialize_message(raw, convert.message_class(contract.TOPICS['diagnostics']))
        for topic, n in announced_published(convert.from_msg('diagnostics', msg)).items():
            if topic in recorded_names and n > announced.get(topic, 0):
                announced[topic] = n

    def make_cb(key):
        name = names[key]
        is_state = key == 'sim_pack_state'
        is_diagnostics = key == 'diagnostics'
        maps_time = key in ('sim_pack_state', 'pack_current_demand')

        def cb(raw: bytes):
            now = time.time_ns()
            received[key] += 1
            try:
                writer.write(name, now, raw)
            except OSError as e:  # lost, counted; the pacing below goes on (the stop is asked for)
                disk_trouble(f'bag write failed ({e}): the open segment is discarded')
            if is_diagnostics:
                note_announced(raw)
            if is_state:
                newest_state_ns[0] = max(newest_state_ns[0], decode_battery_loop(raw)[0])
            if maps_time and not sim_zero:
                sim_zero.append(now - decode_battery_loop(raw)[0])
                writer.set_custom_data('hail.time.sim_zero_wall_ns', str(sim_zero[0]))
            if writer.segments_closed != closed_reported[0]:
                closed_reported[0] = writer.segments_closed
                log.info(f'segment {closed_reported[0]} closed: {sum(received.values())} messages so far')
        return cb

    from std_srvs.srv import Trigger
    safe_stop = node.create_client(Trigger, contract.SERVICES['safe_stop'].name)
    disk = {'reason': '', 'asked': False, 'error': ''}
    min_free = p['min_free_mb'] * 1e6

    def disk_trouble(reason: str) -> None:
        """Named once (a status and a log line), and a safe stop asked of the supervisor once."""
        if reason.startswith('bag write failed'):
            if disk['error']:
                return
            disk['error'] = reason
        if not disk['reason']:
            disk['reason'] = reason
        log.error(f'disk: {reason}')
        publish_diagnostics()
        if not disk['asked']:
            disk['asked'] = True
            safe_stop.call_async(Trigger.Request())  # its events say what it does

    def check_disk() -> None:
        if not min_free or disk['reason']:
            return
        free = free_bytes(bag_path)
        if free < min_free:
            try:
                writer.flush()  # what is recorded so far in a closed, readable segment
            except OSError as e:
                disk['error'] = f'segment close failed ({e}): discarded'
            disk_trouble(f'{free / 1e6:.2f} MB free on the bag\'s disk, below the {min_free / 1e6:g} MB '
                         'margin: safe stop requested')

    subs = []
    for k in keys:
        spec = contract.TOPICS[k]
        writer.add_topic(names[k], spec.msg_type, spec.qos.for_writer())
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
        entries = (r.StatusEntry(r.Level.OK, f'{contract.RECORDER_NODE}: bag', f'recording to {bag_path}',
                                 'rosbags-mcap',
                                 tuple((names[k], str(n)) for k, n in received.items())
                                 + (('segments_closed', str(writer.segments_closed)),
                                    ('lost_messages', str(writer.lost_messages)))),)
        if disk['reason']:
            entries += (r.StatusEntry(r.Level.ERROR, f'{contract.RECORDER_NODE}: disk', disk['reason'],
                                      'rosbags-mcap', (('free_bytes', str(free_bytes(bag_path))),
                                                       ('write_error', disk['error']))),)
        diag.publish(r.DiagnosticsReport(time.time_ns(), entries))

    def every_second():
        check_disk()
        publish_diagnostics()

    node.create_timer(1.0 / contract.DIAGNOSTICS_RATE_HZ, every_second)
    publish_diagnostics()  # at once: it tells the trial runner the bag is open (transient local)
    closing = []

    def on_close(req, resp):
        closing.append(True)
        resp.success, resp.message = True, f'closing {bag_path}'
        return resp

    # only the trial's supervisor (and runner) while it runs: hail_msgs_py.ros.refused_caller
    node.create_service(Trigger, contract.SERVICES['close_bag'].name,
                        supervised_service(node, 'close_bag', on_close, p['supervised']))
    log.info(f'recording {len(keys)} topics to {bag_path} (segments every {segment_s} s)')
    from rclpy.executors import SingleThreadedExecutor
    executor = SingleThreadedExecutor()  # one executor for the whole run: no per-spin set-up
    executor.add_node(node)
    try:
        while not closing:
            executor.spin_once(timeout_sec=0.1)
        # drain what is still queued before closing, so the last exchanges and events are in the
        # bag: until the bag holds every total the publishers announced and nothing arrived for
        # 1 s (CI under load once closed a bag 12 telemetry messages short after 0.3 s of quiet:
        # a reliable repair can take longer); at most 5 s once nothing is short, 20 s in all
        start = time.monotonic()
        quiet_since, seen = start, -1
        got = {names[k]: k for k in keys}
        while True:
            executor.spin_once(timeout_sec=0.05)
            now = time.monotonic()
            total = sum(received.values())
            if total != seen:
                seen, quiet_since = total, now
            short = {t: n - received[got[t]] for t, n in announced.items() if received[got[t]] < n}
            if not short and (now - quiet_since >= 1.0 or now - start >= 5.0):
                break
            if now - start >= 20.0:
                log.error(f'closing the bag short of what was published: {short} messages missing')
                break
    except shutdown_exceptions():
        pass
    except Exception:
        if rclpy.ok():
            raise
        # the context was shut down under a spin (SIGTERM): the clean exit below all the same
    finally:
        try:
            writer.close()
        except OSError as e:  # the open segment is discarded; the closed ones stay listed
            log.error(f'the last segment was not closed: {e}')
        print(f'bag closed: {bag_path}, {sum(writer.counts.values())} messages, '
              f'{writer.segments_closed} segments, {writer.lost_messages} messages lost', flush=True)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
