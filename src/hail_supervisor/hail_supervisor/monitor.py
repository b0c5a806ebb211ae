"""What `hail monitor` shows, without ROS: a model fed with contract records, and its renderings.

MonitorModel keeps the latest of everything a trial publishes at telemetry rate or slower (pack
states of the sim, twin, test pack and logger, drive state, test-pack temperature, /diagnostics
of every node of its namespace, the supervisor's events) and turns it into one plain dict, `view()`, which the
terminal view (rich) and the JSON-lines output both render. Loop topics (1 kHz) are not
watched: a monitor, possibly on another machine, must not load the trial.
"""

from __future__ import annotations

import collections
import math
import time
from dataclasses import dataclass, field

from hail_msgs_py import contract
from hail_msgs_py import records as r

NODES = (contract.SIM_NODE, contract.BRIDGE_NODE, contract.RECORDER_NODE, contract.SUPERVISOR_NODE)
LOST_AFTER_S = 3.0  # a node whose /diagnostics (1 Hz) is this old is shown as lost
RATE_WINDOW_S = 2.0  # sim-vs-wall rate over this many wall seconds of telemetry
KNOT_M_S = 1852.0 / 3600.0
TIMING_KEYS = ('p50_us', 'p99_us', 'max_us', 'overruns', 'missed_periods', 'missed_exchanges',
               'duplicates', 'scheduler')


def _num(values: dict, key: str) -> float:
    try:
        return float(values[key])
    except (KeyError, ValueError):
        return math.nan


def _finite(x: float):
    return x if isinstance(x, (int, float)) and math.isfinite(x) else None


@dataclass
class MonitorModel:
    clock: callable = time.monotonic
    events_kept: int = 50
    started_at: float = field(default=0.0)
    # the trial's namespace: /diagnostics is global, and a status from another rig of the domain
    # (it names its namespace, contract.NAMESPACE_KEY) is not shown
    namespace: str = contract.DEFAULT_NAMESPACE
    packs: dict = field(default_factory=dict)  # source -> (PackState, received)
    drive: tuple | None = None  # (DriveState, received)
    temperature: tuple | None = None  # (TemperatureReading, received)
    diagnostics: dict = field(default_factory=dict)  # entry name -> (StatusEntry, node, received)
    events: collections.deque = field(default_factory=collections.deque)
    commands: collections.deque = field(default_factory=lambda: collections.deque(maxlen=3))
    first_data_s: float | None = None
    _rate: collections.deque = field(default_factory=collections.deque)  # (received, stamp_ns)
    _event_keys: set = field(default_factory=set)

    def __post_init__(self):
        self.started_at = self.started_at or self.clock()

    # -- inputs ----------------------------------------------------------------------------------
    def on_pack_state(self, s: r.PackState) -> None:
        now = self.clock()
        self.packs[s.source] = (s, now)
        if s.source == 'sim':
            if self.first_data_s is None:
                self.first_data_s = now - self.started_at
            q = self._rate
            if q and s.stamp_ns < q[-1][1]:
                q.clear()  # the sim restarted from an earlier snapshot
            q.append((now, s.stamp_ns))
            while len(q) > 2 and now - q[0][0] > RATE_WINDOW_S:
                q.popleft()

    def on_drive(self, d: r.DriveState) -> None:
        self.drive = (d, self.clock())

    def on_temperature(self, t: r.TemperatureReading) -> None:
        self.temperature = (t, self.clock())

    def on_diagnostics(self, rep: r.DiagnosticsReport) -> None:
        now = self.clock()
        for e in rep.entries:
            if contract.from_namespace(e, self.namespace):
                self.diagnostics[e.name] = (e, e.name.split(':')[0], now)

    def on_events(self, rep: r.DiagnosticsReport) -> None:
        for e in rep.entries:
            # a transient-local history can arrive twice (monitor re-matched): keep one of each
            key = (rep.stamp_ns, e.name, e.message)
            if key in self._event_keys:
                continue
            self._event_keys.add(key)
            self.events.append((rep.stamp_ns, e))
            while len(self.events) > self.events_kept:
                self.events.popleft()

    def note_command(self, command: str, ok: bool, message: str, latency_s: float) -> None:
        self.commands.append({'command': command, 'ok': ok, 'message': message,
                              'latency_ms': round(latency_s * 1e3, 1)})

    # -- the view --------------------------------------------------------------------------------
    def _values(self, name: str) -> dict:
        got = self.diagnostics.get(name)
        return dict(got[0].values) if got else {}

    def sim_rate(self) -> float | None:
        """Sim seconds per wall second over the last RATE_WINDOW_S (None: not enough data)."""
        q = self._rate
        if len(q) < 2 or q[-1][0] - q[0][0] < 0.2:
            return None
        return (q[-1][1] - q[0][1]) * 1e-9 / (q[-1][0] - q[0][0])

    def trial_ended(self) -> bool:
        if any(e.name == 'shutdown.bag' for _, e in self.events):
            return True
        loop = self._values(f'{contract.SIM_NODE}: loop')
        return loop.get('finished') == 'true' and contract.SUPERVISOR_NODE not in self._nodes_seen()

    def _nodes_seen(self) -> set:
        return {node for _, node, _ in self.diagnostics.values()}

    def view(self) -> dict:
        now = self.clock()
        loop = self._values(f'{contract.SIM_NODE}: loop')
        sim_t = _num(loop, 'sim_time_s')
        if 'sim' in self.packs:  # telemetry is fresher than the 1 Hz diagnostics
            sim_t = self.packs['sim'][0].stamp_ns * 1e-9
        duration = _num(loop, 'duration_s')
        rate = self.sim_rate()
        # the state comes with the sim's 1 Hz diagnostics; telemetry alone says only that it is there
        state = loop.get('state') or ('connecting' if 'sim' in self.packs else 'no trial seen')
        if loop.get('finished') == 'true':
            state = 'finished'
        if any(e.name == 'shutdown.begin' for _, e in self.events) and not self.trial_ended():
            state = 'shutting down'
        remaining = duration - sim_t if math.isfinite(duration) and math.isfinite(sim_t) else math.nan
        eta = remaining / rate if rate and rate > 0 and state == 'running' else math.nan
        packs = {}
        for src in contract.PACK_SOURCES:
            if src not in self.packs:
                continue
            s, got = self.packs[src]
            packs[src] = {'voltage_v': _finite(s.voltage_v), 'current_a': _finite(s.current_a),
                          'power_w': _finite(s.voltage_v * s.current_a), 'soc': _finite(s.soc),
                          'temperature_c': _finite(s.temperature_c), 'health': s.health.name,
                          'stamp_s': s.stamp_ns * 1e-9, 'age_s': round(now - got, 3)}
        drive = None
        if self.drive:
            d, got = self.drive
            drive = {'motor_rpm': d.motor_speed_rad_s * 60 / (2 * math.pi), 'torque_nm': d.motor_torque_nm,
                     'speed_m_s': d.vehicle_speed_m_s, 'speed_kn': d.vehicle_speed_m_s / KNOT_M_S,
                     'distance_m': d.vehicle_distance_m, 'age_s': round(now - got, 3)}
        nodes = {}
        for name, (e, node, got) in sorted(self.diagnostics.items()):
            n = nodes.setdefault(node, {'level': 'OK', 'age_s': math.inf, 'parts': {}})
            age = now - got
            n['age_s'] = round(min(n['age_s'], age), 3)
            n['parts'][name] = {'level': e.level.name, 'message': e.message}
            if e.level > r.Level[n['level']]:
                n['level'] = e.level.name
        for n in nodes.values():
            if n['age_s'] > LOST_AFTER_S and state not in ('finished',):
                n['level'] = 'STALE'
        alarms = [f'{name}: {e.message}' for name, (e, _, got) in sorted(self.diagnostics.items())
                  if e.level >= r.Level.WARN and not (e.name.endswith(': loop') and loop.get('finished'))]
        alarms += [f'{node}: no diagnostics for {n["age_s"]:.0f} s' for node, n in nodes.items()
                   if n['level'] == 'STALE']
        timing = {k: loop[k] for k in TIMING_KEYS if k in loop}
        recorder = self._values(f'{contract.RECORDER_NODE}: bag')
        sim_entry = self.diagnostics.get(f'{contract.SIM_NODE}: loop')
        return {
            'trial': loop.get('trial') or (sim_entry[0].hardware_id if sim_entry else ''),
            'mode': loop.get('mode', ''), 'timing_mode': loop.get('timing', ''), 'state': state,
            'sim_time_s': _finite(sim_t), 'duration_s': _finite(duration),
            'wall_s': _finite(_num(loop, 'wall_s')), 'rate_x': rate, 'eta_s': _finite(eta),
            'soc': packs.get('sim', {}).get('soc'),
            'packs': packs, 'drive': drive,
            'test_pack_temperature_c': (_finite(self.temperature[0].temperature_c)
                                        if self.temperature else None),
            'timing': timing,
            'recorded': {k: v for k, v in recorder.items() if k.startswith('/')},
            'nodes': nodes, 'alarms': alarms,
            'events': [{'stamp_s': st * 1e-9, 'level': e.level.name, 'name': e.name, 'message': e.message}
                       for st, e in self.events],
            'commands': list(self.commands),
            'first_data_s': self.first_data_s, 'monitor_s': round(now - self.started_at, 3),
        }


# -- terminal rendering ----------------------------------------------------------------------
LEVEL_STYLE = {'OK': 'green', 'WARN': 'yellow', 'ERROR': 'bold red', 'STALE': 'magenta'}
STATE_STYLE = {'running': 'bold green', 'paused': 'bold yellow', 'finished': 'bold cyan',
               'shutting down': 'bold red'}
KEYS_HELP = '[p] pause  [r] resume  [s] snapshot  [X] safe stop  [q] quit'


def _hms(x) -> str:
    if x is None or not math.isfinite(x):
        return '--:--:--'
    x = int(round(x))
    return f'{x // 3600:02d}:{x // 60 % 60:02d}:{x % 60:02d}'


def _f(x, fmt: str) -> str:
    return '-' if x is None else format(x, fmt)


def render(view: dict, domain: str = '', keys: bool = False, namespace: str = ''):
    """A rich renderable of one view (a fixed layout, so a live refresh does not flicker)."""
    from rich.console import Group
    from rich.table import Table
    from rich.text import Text

    head = Text()
    head.append('HAIL monitor', style='bold')
    if domain:
        head.append(f'  domain {domain}')
    if namespace:
        head.append(f'  namespace {namespace}')
    head.append(f'  trial {view["trial"] or "-"}  {view["mode"] or "-"}/{view["timing_mode"] or "-"}  ')
    head.append(view['state'].upper(), style=STATE_STYLE.get(view['state'], 'bold'))
    sim = Text(f'sim {_hms(view["sim_time_s"])} / {_hms(view["duration_s"])}')
    if view['sim_time_s'] is not None and view['duration_s']:
        sim.append(f' ({100 * view["sim_time_s"] / view["duration_s"]:.0f} %)')
    sim.append(f'   wall {_hms(view["wall_s"])}   ')
    sim.append(f'{view["rate_x"]:.2f}x real time' if view['rate_x'] else 'rate -')
    sim.append(f'   ETA {_hms(view["eta_s"])}   SOC {_f(view["soc"], ".4f")}')

    packs = Table(box=None, pad_edge=False, expand=False)
    for col in ('pack', 'V', 'A', 'W', 'SOC', 'degC', 'health', 'age s'):
        packs.add_column(col, justify='left' if col in ('pack', 'health') else 'right')
    for src, p in view['packs'].items():
        packs.add_row(src, _f(p['voltage_v'], '.3f'), _f(p['current_a'], '.3f'), _f(p['power_w'], '.2f'),
                      _f(p['soc'], '.4f'), _f(p['temperature_c'], '.1f'), p['health'], f'{p["age_s"]:.1f}')
    if not view['packs']:
        packs.add_row('waiting for pack telemetry...', *[''] * 7)
    d = view['drive']
    drive = Text('drive: ' + (f'motor {d["motor_rpm"]:.0f} rpm {d["torque_nm"]:.2f} N m   vehicle '
                              f'{d["speed_m_s"]:.2f} m/s ({d["speed_kn"]:.2f} kn), {d["distance_m"]:.0f} m'
                              if d else '-'))
    if view['test_pack_temperature_c'] is not None:
        drive.append(f'   test pack {view["test_pack_temperature_c"]:.1f} degC')
    t = view['timing']
    timing = Text('timing: ' + ('  '.join(f'{k} {v}' for k, v in t.items()) if t else '-'))
    nodes = Text('nodes: ')
    for name, n in view['nodes'].items():
        nodes.append(f'{name} ', style=LEVEL_STYLE.get(n['level'], ''))
        nodes.append(f'{n["level"].lower()} ({n["age_s"]:.1f} s)  ')
    if not view['nodes']:
        nodes.append('none seen yet')
    rec = view['recorded']
    if rec:
        nodes.append(f' recorded {sum(int(v) for v in rec.values() if v.isdigit())} msgs')
    alarms = Text('alarms: ')
    if view['alarms']:
        alarms.append('; '.join(view['alarms'][:4]), style='bold red')
    else:
        alarms.append('none', style='green')
    events = Table(box=None, pad_edge=False, show_header=True)
    for col in ('UTC', 'event', 'message'):
        events.add_column(col, no_wrap=col != 'message', overflow='ellipsis')
    for e in view['events'][-8:]:  # the supervisor stamps events with wall time
        events.add_row(time.strftime('%H:%M:%S', time.gmtime(e['stamp_s'])),
                       Text(e['name'], style=LEVEL_STYLE.get(e['level'], '')), e['message'])
    parts = [head, sim, packs, drive, timing, nodes, alarms, Text('events:'), events]
    if view['commands']:
        c = view['commands'][-1]
        parts.append(Text(f'last command: {c["command"]} -> {"ok" if c["ok"] else "FAILED"}: '
                          f'{c["message"]} ({c["latency_ms"]} ms)', style='green' if c['ok'] else 'red'))
    if keys:
        parts.append(Text(KEYS_HELP, style='dim'))
    return Group(*parts)
