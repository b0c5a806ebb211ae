"""The HAIL node contract: names, standard message types, units, QoS and nominal rates.

Plain data, no ROS import, so cores, docs and non-ROS clients can read it. `python -m
hail_msgs_py.contract` prints it as a Markdown table (docs/contract.md is generated from it).

Names are relative, resolved in the node's namespace: the trial namespace, DEFAULT_NAMESPACE
(/hail) unless `hail trial --namespace NS` or `--ros-args -r __ns:=NS` moves a node, and with it
every one of its topics and services (`sim/pack_state` is /hail/sim/pack_state, or
/rig2/sim/pack_state). Two exceptions, as ROS has them: /clock and /diagnostics are global, one per
domain. Two rigs sharing a domain therefore share those two; a HAIL node's statuses on
/diagnostics carry its namespace (the value NAMESPACE_KEY) so that every reader (supervisor,
runner, monitor, report) keeps only its own rig's. The recorder records its namespace's topics
plus /diagnostics and /clock, under their fully qualified names.
DDS names: ROS topic /a/b is DDS topic rt/a/b with type <pkg>::msg::dds_::<Type>_.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from . import records as r

# Node names (one of each per trial, in the trial's namespace).
SIM_NODE = 'hail_sim'
BRIDGE_NODE = 'hail_bridge'  # a lifecycle node: <ns>/hail_bridge/change_state etc. are standard
SUPERVISOR_NODE = 'hail_supervisor'
SUPERVISOR_OPERATOR_NODE = 'hail_supervisor_operator'  # the supervisor's services and clients
RUNNER_NODE = 'hail_trial_runner'  # `hail trial`'s own node: readiness, progress, its safe stop
# Who may call a `supervised` service while the trial's supervisor is on the graph: the trial's
# controllers, told by node name (rclpy does not expose a request's writer GUID, and DDS without
# security cannot authenticate a node name: this stops a stray tool, not an attacker;
# docs/contract.md "Authority").
TRIAL_CONTROLLERS = (SUPERVISOR_OPERATOR_NODE, RUNNER_NODE)
RECORDER_NODE = 'hail_recorder'
# Relative names: the bridge's own lifecycle services (its `~/get_state`), in the namespace
BRIDGE_GET_STATE = f'{BRIDGE_NODE}/get_state'
BRIDGE_CHANGE_STATE = f'{BRIDGE_NODE}/change_state'
BRIDGE_TRANSITION_EVENT = f'{BRIDGE_NODE}/transition_event'

# The trial namespace every node starts in unless remapped (`-r __ns:=/rig2`, `hail trial
# --namespace /rig2`); relative contract names resolve in it.
DEFAULT_NAMESPACE = '/hail'
# A HAIL node's /diagnostics statuses carry this value: the node's namespace (the rig).
NAMESPACE_KEY = 'namespace'
# The bridge's instruments status on /diagnostics, and its value that carries the test pack's
# open-circuit voltage a cell, measured at activation (0 A, before the supply's output): a trial
# with initial_soc_from: test_pack_ocv starts its sim pack there.
BRIDGE_INSTRUMENTS_STATUS = f'{BRIDGE_NODE}: instruments'
OPEN_CIRCUIT_CELL_KEY = 'open_circuit_cell_v'

# Nominal rates. The I/O period is a whole number of plant steps; the trial config sets the real
# value and these are the defaults.
IO_RATE_HZ = 1000.0
TELEMETRY_RATE_HZ = 50.0
DIAGNOSTICS_RATE_HZ = 1.0
LOGGER_PERIOD_S = 2.0  # the independent logger (the seed's external DAQ)

PACK_SOURCES = ('sim', 'twin', 'test_pack', 'logger')


@dataclass(frozen=True)
class QosSpec:
    reliable: bool
    transient_local: bool
    depth: int  # the readers' history (and the writers', unless writer_depth)
    # A writer's history where it differs: what a transient-local late joiner is sent.
    writer_depth: int | None = None

    def for_writer(self) -> 'QosSpec':
        return QosSpec(self.reliable, self.transient_local, self.writer_depth or self.depth)


# Loop messages: nothing may be lost (lockstep waits on every reply, the recorder keeps every
# exchange). KEEP_LAST on a reliable writer drops the oldest unacknowledged sample when a reader
# lags by more than the depth, and so does a reader whose executor lags, so the depth is the slack
# a slow reader (the recorder on a loaded machine) gets: 10 000 = 10 s at 1 kHz, 30 s of a 12 h
# lockstep trial's 330 exchanges a second (at depth 1000 such a trial lost 4 demands while the
# machine's two cores also ran a test suite). Bounded so a stalled peer cannot grow memory without
# limit (about 2 MB a topic); not KEEP_ALL, which would block the realtime loop behind a slow reader.
QOS_LOOP = QosSpec(reliable=True, transient_local=False, depth=10000)
# Telemetry: reliable, with slack for the recorder (lockstep publishes it every period too).
QOS_TELEMETRY = QosSpec(reliable=True, transient_local=False, depth=5000)
# Events: late joiners (a monitor started mid-trial, a restarted recorder) get the history.
QOS_EVENTS = QosSpec(reliable=True, transient_local=True, depth=200)
# /diagnostics: reliable, and transient local so a late joiner (a monitor started mid-trial) gets
# every node's last report at once instead of up to a second later; such a writer still serves
# the volatile readers ROS tools use. Each writer keeps only its last report (each report is the
# node's whole state): with five, a late monitor drew a frame from an older one ('running') before
# the newest ('paused') was taken. The readers keep several, one per node and to spare. /clock as
# ROS tools expect it (a reliable writer also serves the best-effort /clock reader of rclpy's
# TimeSource).
QOS_DIAGNOSTICS = QosSpec(reliable=True, transient_local=True, depth=5, writer_depth=1)
# /clock: not rclpy's 10: a lockstep run publishes it every period, several hundred times a wall
# second; the recorder lost a few at depth 10 and 301 of a 12 h trial's 86 400 at depth 100 on a
# loaded machine.
QOS_CLOCK = QosSpec(reliable=True, transient_local=False, depth=5000)
# the run manifest: one message, for late joiners (the recorder, a monitor started mid-trial)
QOS_MANIFEST = QosSpec(reliable=True, transient_local=True, depth=1)
# the recorder's progress: only the newest matters, and a restarted sim needs it at once
QOS_PROGRESS = QosSpec(reliable=True, transient_local=True, depth=1)


@dataclass(frozen=True)
class TopicSpec:
    key: str
    name: str
    msg_type: str  # ROS interface name, pkg/msg/Type
    record: type
    qos: QosSpec
    rate: str  # 'io', 'block' (every block_samples periods), 'telemetry', 'diagnostics', 'logger', 'event'
    publisher: str
    description: str
    fields: tuple[tuple[str, str], ...]  # (message field, meaning and unit)

    @property
    def is_global(self) -> bool:
        """/clock and /diagnostics: one per domain, not moved by a namespace."""
        return self.name.startswith('/')

    def full_name(self, namespace: str = DEFAULT_NAMESPACE) -> str:
        """The fully qualified name in ``namespace`` (what `ros2 topic list` and the bag show)."""
        return resolve_name(self.name, namespace)


BATTERY_STATE = 'sensor_msgs/msg/BatteryState'
MULTI_ARRAY = 'std_msgs/msg/Float64MultiArray'
# the columns of the block topics' B x F arrays (layout.dim[1].label, comma separated)
BLOCK_DEMAND_FIELDS = ('stamp_ns', 'current_a', 'twin_voltage_v')
BLOCK_FEEDBACK_FIELDS = ('stamp_ns', 'voltage_v', 'current_a', 'temperature_c', 'health', 'load_on')

TOPICS: dict[str, TopicSpec] = {t.key: t for t in (
    TopicSpec(
        'pack_current_demand', 'sim/pack_current_demand', BATTERY_STATE,
        r.PackCurrentDemand, QOS_LOOP, 'io', SIM_NODE,
        'Pack current the simulated pack must deliver during this I/O period.',
        (('header.stamp', 'sim time of the start of the I/O period'),
         ('current', 'demanded pack current, A, NEGATIVE = discharge (ROS BatteryState)'),
         ('voltage', 'twin model pack voltage for the same period, V (NaN if no twin)'))),
    TopicSpec(
        'pack_feedback', 'bridge/pack_feedback', BATTERY_STATE,
        r.PackFeedback, QOS_LOOP, 'io', BRIDGE_NODE,
        'Reply to one demand: test-pack readings scaled to the simulated pack.',
        (('header.stamp', 'the stamp of the demand answered'),
         ('voltage', 'median-filtered pack voltage scaled to the sim pack, V'),
         ('current', 'measured current scaled to the sim pack, A, NEGATIVE = discharge'),
         ('temperature', 'test-pack temperature, degC'),
         ('power_supply_health', 'GOOD, or the trip: OVERHEAT, OVERVOLTAGE, DEAD (under-voltage), '
                                 'WATCHDOG_TIMER_EXPIRE, UNSPEC_FAILURE (instrument fault)'),
         ('power_supply_status', 'NOT_CHARGING = load input off, else DISCHARGING/CHARGING'))),
    TopicSpec(
        'pack_current_demand_block', 'sim/pack_current_demand_block', MULTI_ARRAY,
        r.PackCurrentDemandBlock, QOS_LOOP, 'block', SIM_NODE,
        'Block-streamed realtime (timing block_samples B > 1): the demands of B consecutive I/O '
        'periods in one message, every B periods; the bridge plays them on its own timed loop.',
        (('layout.dim[0]', 'label "sample", size B, stride 3 B'),
         ('layout.dim[1]', f'label "{",".join(BLOCK_DEMAND_FIELDS)}", size 3, stride 3'),
         ('data', 'row-major B x 3: per sample its period\'s sim time, integer ns as float64 (exact to '
                  '2^53 ns, 104 days), the demanded current, A, + = discharge (the records\' sign, not '
                  'BatteryState\'s), the twin voltage, V'))),
    TopicSpec(
        'pack_feedback_block', 'bridge/pack_feedback_block', MULTI_ARRAY,
        r.PackFeedbackBlock, QOS_LOOP, 'block', BRIDGE_NODE,
        'Reply to one demand block, sent when its last sample has been played: one row per sample.',
        (('layout.dim[0]', 'label "sample", size B, stride 6 B'),
         ('layout.dim[1]', f'label "{",".join(BLOCK_FEEDBACK_FIELDS)}", size 6, stride 6'),
         ('data', 'row-major B x 6: per sample the stamp of the demand it answers (ns as float64), '
                  'as bridge/pack_feedback: voltage V, current A (+ = discharge), temperature degC, '
                  'health (BatteryState POWER_SUPPLY_HEALTH_*), load on (1/0)'))),
    TopicSpec(
        'sim_pack_state', 'sim/pack_state', BATTERY_STATE,
        r.PackState, QOS_TELEMETRY, 'telemetry', SIM_NODE,
        'The pack the plant runs on (its model in pure mode, the hardware feedback in HAIL modes).',
        (('header.stamp', 'sim time'), ('header.frame_id', 'source: sim'),
         ('voltage', 'V'), ('current', 'A, NEGATIVE = discharge'), ('percentage', 'SOC, 0..1'),
         ('charge', 'remaining charge, Ah'), ('capacity', 'full charge, Ah'),
         ('temperature', 'degC'), ('cell_voltage', 'per series cell, V (may be empty)'))),
    TopicSpec(
        'twin_pack_state', 'sim/twin_pack_state', BATTERY_STATE,
        r.PackState, QOS_TELEMETRY, 'telemetry', SIM_NODE,
        'The simulated twin of the pack, run alongside the hardware in HAIL modes.',
        (('header.frame_id', 'source: twin'), ('*', 'as sim/pack_state'))),
    TopicSpec(
        'test_pack_state', 'bridge/test_pack', BATTERY_STATE,
        r.PackState, QOS_TELEMETRY, 'telemetry', BRIDGE_NODE,
        'Raw (unscaled, unfiltered) test-pack measurements.',
        (('header.frame_id', 'source: test_pack'), ('voltage', 'V, test pack'),
         ('current', 'A, test pack, NEGATIVE = discharge'),
         ('percentage', 'NaN: the test pack SOC is not measured'))),
    TopicSpec(
        'logger_pack_state', 'bridge/logger', BATTERY_STATE,
        r.PackState, QOS_TELEMETRY, 'logger', BRIDGE_NODE,
        'The independent logger (the seed\'s external DAQ), every 2 s. Stamped on sim time from the '
        'logger\'s own clock: in realtime the bridge shifts its samples by the offset of that clock '
        'to the demands\' sim time (one LOG:TIME? query against the arrivals of the demands) and '
        'drops those taken before sim time 0; in lockstep the emulated logger\'s clock is sim time.',
        (('header.frame_id', 'source: logger'), ('voltage', 'V, test pack'),
         ('current', 'A, test pack, NEGATIVE = discharge'))),
    TopicSpec(
        'test_pack_temperature', 'bridge/temperature', 'sensor_msgs/msg/Temperature',
        r.TemperatureReading, QOS_TELEMETRY, 'telemetry', BRIDGE_NODE,
        'Test-pack temperature from the LM35-style sensor path.',
        (('temperature', 'degC'), ('variance', 'degC^2, 0 = unknown'),
         ('header.frame_id', 'sensor location'))),
    TopicSpec(
        'drive_state', 'sim/drive_state', 'sensor_msgs/msg/JointState',
        r.DriveState, QOS_TELEMETRY, 'telemetry', SIM_NODE,
        'Machine and vehicle state.',
        (('name', '["motor", "vehicle"]'),
         ('position', 'motor: mechanical angle, rad [0, 2 pi); vehicle: distance, m'),
         ('velocity', 'motor: shaft speed, rad/s; vehicle: speed, m/s'),
         ('effort', 'motor: electromagnetic torque, N m; vehicle: traction force, N'))),
    TopicSpec(
        'events', 'supervisor/events', 'diagnostic_msgs/msg/DiagnosticArray',
        r.DiagnosticsReport, QOS_EVENTS, 'event', SUPERVISOR_NODE,
        'Supervisor events: limit warnings and trips, operator commands, shutdown steps, restarts.',
        (('status[].level', 'OK/WARN/ERROR'), ('status[].name', 'event kind'),
         ('status[].message', 'human-readable reason'), ('status[].values', 'key/value detail'))),
    TopicSpec(
        'run_manifest', 'supervisor/run_manifest', 'std_msgs/msg/String',
        r.Text, QOS_MANIFEST, 'event', SUPERVISOR_NODE,
        'The run manifest (manifest.json: trial, timing, packs, bench, limits with their sources, '
        'software), published once at start. Recorded, so the bag keeps its provenance through a '
        'conversion (rosbags-convert drops the bag\'s custom data).',
        (('data', 'the manifest as JSON (hail_msgs_py.manifest.RunManifest)'),)),
    TopicSpec(
        'diagnostics', '/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray',
        r.DiagnosticsReport, QOS_DIAGNOSTICS, 'diagnostics', 'every node',
        'Node health: instrument identity and state, limits, timing, link health.',
        (('status[].name', '<node>: <part>'),)),
    TopicSpec(
        'recorder_progress', 'recorder/progress', 'rosgraph_msgs/msg/Clock',
        r.ClockTick, QOS_PROGRESS, 'telemetry', RECORDER_NODE,
        'Stamp of the newest sim/pack_state the recorder has written: a lockstep sim runs at '
        'most recorder_lead_periods ahead of it, so a starved recorder slows the trial instead of '
        'losing messages. Not recorded.',
        (('clock', 'sim time of the newest recorded pack state'),)),
    TopicSpec(
        'clock', '/clock', 'rosgraph_msgs/msg/Clock',
        r.ClockTick, QOS_CLOCK, 'telemetry', SIM_NODE,
        'Sim time, with each telemetry update in asap and lockstep timing (sim time is not wall time '
        'there), for ROS tools and foreign nodes run with use_sim_time. None in realtime, where sim time '
        'runs with the wall clock (a bag records the wall time of sim time 0). HAIL nodes do not use '
        'use_sim_time: every message carries its exact sim-time stamp.',
        (('clock', 'sim time'),)),
)}

# The clock each topic's header.stamp is on (docs/run.md, "Time"). A bag's log time (MCAP log_time,
# rosbag2's receive time) is always the recorder's wall clock at receipt.
TIME_BASES = {
    'sim': 'integer ns of sim time since the trial started (k x plant step, never accumulated)',
    'wall': 'the publisher\'s system clock, ns since the Unix epoch (UTC)',
    'none': 'no header (the bag\'s log time says when it was received)',
}
STAMP_BASE = {'pack_current_demand': 'sim', 'pack_feedback': 'sim',
              'pack_current_demand_block': 'sim', 'pack_feedback_block': 'sim', 'sim_pack_state': 'sim',
              'twin_pack_state': 'sim', 'test_pack_state': 'sim', 'logger_pack_state': 'sim',
              'test_pack_temperature': 'sim', 'drive_state': 'sim', 'events': 'wall',
              'diagnostics': 'wall', 'recorder_progress': 'sim', 'clock': 'sim',
              'run_manifest': 'none'}


@dataclass(frozen=True)
class ServiceSpec:
    key: str
    name: str
    srv_type: str
    server: str
    description: str
    supervised: bool = False  # only the trial's controllers while a supervisor runs (TRIAL_CONTROLLERS)

    def full_name(self, namespace: str = DEFAULT_NAMESPACE) -> str:
        return resolve_name(self.name, namespace)


SERVICES: dict[str, ServiceSpec] = {s.key: s for s in (
    ServiceSpec('snapshot', 'sim/snapshot', 'std_srvs/srv/Trigger', SIM_NODE,
                'Write a snapshot now; the reply message is its path.', supervised=True),
    ServiceSpec('pause', 'sim/pause', 'std_srvs/srv/SetBool', SIM_NODE,
                'data=true pauses the plant (demand held at 0 A), data=false resumes.', supervised=True),
    ServiceSpec('stop', 'sim/stop', 'std_srvs/srv/Trigger', SIM_NODE,
                'End the trial normally.', supervised=True),
    ServiceSpec('bridge_state', 'bridge/state', 'std_srvs/srv/Trigger', BRIDGE_NODE,
                'The bridge\'s complete state as JSON in the reply message (filters, slew limiter, '
                'protection counters, the emulator\'s state in lockstep), for a snapshot taken at a '
                'period boundary; success=false (and why) unless active and untripped.'),
    ServiceSpec('safe_stop', 'supervisor/safe_stop', 'std_srvs/srv/Trigger', SUPERVISOR_NODE,
                'Operator safe stop: bridge to the safe state first, then the sim, then the bag.'),
    ServiceSpec('operator_pause', 'supervisor/pause', 'std_srvs/srv/SetBool', SUPERVISOR_NODE,
                'Operator pause (data=true) / resume (data=false): forwarded to the sim, the reply '
                'is the sim\'s confirmation, both recorded as events.'),
    ServiceSpec('operator_snapshot', 'supervisor/snapshot', 'std_srvs/srv/Trigger',
                SUPERVISOR_NODE, 'Operator snapshot now: forwarded to the sim, the path recorded as an '
                'event.'),
    ServiceSpec('close_bag', 'recorder/close', 'std_srvs/srv/Trigger', RECORDER_NODE,
                'Close the bag (the last step of a shutdown) and exit.', supervised=True),
)}


def topic(key: str) -> TopicSpec:
    try:
        return TOPICS[key]
    except KeyError:
        raise KeyError(f'unknown HAIL topic {key!r}; known: {", ".join(TOPICS)}') from None


def dds_topic_name(ros_name: str, namespace: str = DEFAULT_NAMESPACE) -> str:
    """DDS topic of a ROS topic (a relative name resolved in ``namespace`` first)."""
    return 'rt' + resolve_name(ros_name, namespace)


_TOKEN = re.compile(r'[A-Za-z_][A-Za-z0-9_]*\Z')
NAMESPACE_MAX_LENGTH = 200  # rmw allows a little more (its node name budget); plenty for a rig


def validate_namespace(namespace: str) -> str:
    """``namespace`` if it is a valid ROS node namespace (absolute, tokens of letters, digits and
    underscores not starting with a digit, no empty token, no trailing slash but for the root
    '/'); ValueError naming the problem otherwise. Plain Python, the rules of rmw_validate_namespace."""
    ns = namespace
    if not isinstance(ns, str) or not ns:
        raise ValueError('a ROS namespace must not be empty (the root namespace is /)')
    if not ns.startswith('/'):
        raise ValueError(f'namespace {ns!r} must be absolute, starting with / (e.g. /{ns})')
    if len(ns) > NAMESPACE_MAX_LENGTH:
        raise ValueError(f'namespace {ns!r} is longer than {NAMESPACE_MAX_LENGTH} characters')
    if ns == '/':
        return ns
    if ns.endswith('/'):
        raise ValueError(f'namespace {ns!r} must not end with / (use {ns.rstrip("/") or "/"})')
    for token in ns[1:].split('/'):
        if not token:
            raise ValueError(f'namespace {ns!r} has an empty token (//)')
        if not _TOKEN.match(token):
            why = 'starts with a digit' if token[0].isdigit() else 'may hold only letters, digits and _'
            raise ValueError(f'namespace {ns!r}: token {token!r} {why}')
    return ns


def resolve_name(name: str, namespace: str = DEFAULT_NAMESPACE) -> str:
    """A contract name as ROS resolves it in a node of ``namespace``: an absolute name (/clock,
    /diagnostics) stays, a relative one goes under the namespace."""
    if name.startswith('/'):
        return name
    return f'{namespace.rstrip("/")}/{name}'


def entry_namespace(entry) -> str | None:
    """The namespace a /diagnostics status (records.StatusEntry) says it comes from, None if it
    names none (not a HAIL node, or one from before namespaces)."""
    for k, v in entry.values:
        if k == NAMESPACE_KEY:
            return v
    return None


def from_namespace(entry, namespace: str) -> bool:
    """Is this /diagnostics status from a node of ``namespace``? One that names no namespace counts
    as local (a bag recorded before namespaces, a single rig)."""
    return entry_namespace(entry) in (None, namespace)


def dds_type_name(msg_type: str) -> str:
    pkg, kind, name = msg_type.split('/')
    return f'{pkg}::{kind}::dds_::{name}_'


def markdown() -> str:
    lines = [f'Names are relative to the trial namespace (default `{DEFAULT_NAMESPACE}`, `hail trial '
             '--namespace NS`, `--ros-args -r __ns:=NS`), except the global '
             + ', '.join(f'`{t.name}`' for t in TOPICS.values() if t.is_global)
             + f' (one per domain, as ROS has them; a HAIL status on /diagnostics carries its node\'s '
             f'namespace as the value `{NAMESPACE_KEY}`). Each node\'s own services (parameters, the '
             f'bridge\'s lifecycle) are `<namespace>/<node>/...`, e.g. `{resolve_name(BRIDGE_GET_STATE)}`.',
             '', '| topic | type | publisher | rate | QoS | meaning |', '|---|---|---|---|---|---|']
    for t in TOPICS.values():
        q = ('reliable' if t.qos.reliable else 'best effort') + (
            ', transient local' if t.qos.transient_local else '') + f', depth {t.qos.depth}' + (
            f' (writer {t.qos.writer_depth})' if t.qos.writer_depth else '')
        lines.append(f'| `{t.name}` | `{t.msg_type}` | {t.publisher} | {t.rate} | {q} | {t.description} |')
    lines += ['', '| service | type | server | callers | meaning |', '|---|---|---|---|---|']
    for s in SERVICES.values():
        callers = ('the trial\'s ' + ', '.join(TRIAL_CONTROLLERS) + ' while a supervisor runs'
                   if s.supervised else 'anyone')
        lines.append(f'| `{s.name}` | `{s.srv_type}` | {s.server} | {callers} | {s.description} |')
    lines += ['', 'Fields and units:', '']
    for t in TOPICS.values():
        lines.append(f'- `{t.name}`: ' + '; '.join(f'`{f}` {m}' for f, m in t.fields))
    lines += ['', "Time bases of `header.stamp` (a bag's log time is the recorder's wall clock at receipt):",
              '']
    for base, meaning in TIME_BASES.items():
        names = [f'`{TOPICS[k].name}`' for k, b in STAMP_BASE.items() if b == base]
        lines.append(f'- {base}, {meaning}: ' + ', '.join(names))
    lines.append("- exception: hail_sim's own `/diagnostics` status carries sim time")
    return '\n'.join(lines) + '\n'


if __name__ == '__main__':
    print(markdown(), end='')
