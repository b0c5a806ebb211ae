"""`hail trial` end to end on the emulated bench: bag, report, limits, Ctrl-C, no process left."""

import json
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from harness import wait_until

from hail_msgs_py.configio import builtin_config_dir
from hail_supervisor.bag import bag_custom_data, read_bag

TRIAL = 'uuv_lwv_3kt_demo'


def hail_trial(node_process, out, *args):
    return node_process([sys.executable, '-m', 'hail_supervisor.cli', 'trial', TRIAL, '--out', str(out),
                         '--fidelity', 'averaged', '--no-progress', *args], name='hail-trial')


def sim_started(out: Path) -> bool:
    """The sim's loop runs (its readers are matched), not just its process."""
    log = out / 'logs' / 'sim.log'
    return log.exists() and 'readers matched: running' in log.read_text()


def children_gone(out: Path):
    run = json.loads((out / 'run.json').read_text())
    return run, all(code is not None for code in run['exit_codes'].values())


def started_pids(out: Path, name: str | None = None) -> list[int]:
    """PIDs the runner started (processes.json), all or those of process ``name``."""
    path = out / 'processes.json'
    procs = json.loads(path.read_text()) if path.exists() else []
    return [p['pid'] for p in procs if name is None or p['name'] == name]


def _pids_alive(out: Path) -> list[int]:
    alive = []
    for pid in started_pids(out):
        try:
            os.kill(pid, 0)
            alive.append(pid)
        except ProcessLookupError:
            pass
    return alive


def test_lockstep_trial_writes_bag_and_report(node_process, tmp_path):
    out = tmp_path / 'run'
    proc = hail_trial(node_process, out, '--bench', 'emulated', '--duration', '20')
    assert proc.wait_exit(240) == 0, proc.output_tail()
    run, gone = children_gone(out)
    assert gone and run['outcome'] == 'complete' and 'mission duration reached' in run['reason']
    assert not _pids_alive(out)
    # the bag carries the run manifest, the same as the run directory's
    from hail_msgs_py.manifest import load_manifest, manifest_from_json
    carried = manifest_from_json(bag_custom_data(out / 'bag')['hail.manifest'])
    assert carried == load_manifest(out)
    assert carried.timing.timing == 'lockstep' and carried.sim_pack.parallel == 111
    assert carried.test_pack.series == 5 and carried.timing.io_period_ns == 10_000_000
    # a domain of its own, leased (not this session's), printed for `hail monitor`, in the record
    ros = carried.ros
    assert ros.namespace == '/hail' and ros.domain_leased
    assert ros.domain_id != int(os.environ['ROS_DOMAIN_ID']) and run['domain_id'] == ros.domain_id
    assert (f'ROS domain {ros.domain_id} (leased), namespace /hail; watch it with: hail monitor '
            f'--domain {ros.domain_id} --namespace /hail') in proc.output()
    report = json.loads((out / 'report' / 'report.json').read_text())
    assert report['unanswered_demands'] == 0
    # every message the sim and the bridge published is in the bag, topic by topic
    counts = {c['topic']: c for c in report['messages']}
    for topic, at_least in (('/hail/sim/pack_current_demand', 2000), ('/hail/bridge/pack_feedback', 2000),
                            ('/hail/sim/pack_state', 1000), ('/hail/bridge/logger', 5), ('/clock', 1000)):
        assert counts[topic]['published'] >= at_least and counts[topic]['missing'] == 0, counts[topic]
    assert counts['/diagnostics']['published'] is None and counts['/diagnostics']['recorded'] > 20
    md = (out / 'report' / 'report.md').read_text()
    assert '## Messages published and recorded' in md and '| `/hail/sim/pack_state` |' in md
    e = report['energy']
    # an ideal emulated bench: HAIL vs Sim far below the 0.1 % target; logger within a few %
    assert e['err_HAIL_vs_Sim_pct'] < 0.1
    assert e['err_logger_vs_Sim_pct'] < 5.0
    assert e['E_Sim_Wh'] == pytest.approx(83 * 20 / 3600, rel=0.1)  # accelerating to about 97 W
    md = (out / 'report' / 'report.md').read_text()
    assert '## Energy' in md and 'shutdown.bag' in md
    for png in ('voltage.png', 'current.png', 'power.png', 'power_startup.png'):
        assert (out / 'report' / png).stat().st_size > 10_000
    topics = {t for t, _, _, _ in read_bag(out / 'bag')}
    assert {'/hail/sim/pack_current_demand', '/hail/bridge/pack_feedback', '/hail/bridge/logger',
            '/hail/supervisor/events', '/clock'} <= topics
    # as a rosbag2 / Foxglove user reads it (the mcap packages, not rosbags): zstd chunks, every
    # channel with its offered QoS, the manifest and the sim-time origin in each file
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    meta = yaml.safe_load((out / 'bag' / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['ros_distro'] == 'jazzy'
    decoded = 0
    for rel in meta['relative_file_paths']:
        with open(out / 'bag' / rel, 'rb') as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            summary = reader.get_summary()
            assert {c.compression for c in summary.chunk_indexes} == {'zstd'}
            offered = {ch.topic: yaml.safe_load(ch.metadata['offered_qos_profiles'])
                       for ch in summary.channels.values()}
            assert all(offered.values()), offered
            assert offered['/hail/supervisor/events'][0]['durability'] == 'transient_local'
            assert offered['/hail/sim/pack_current_demand'][0]['durability'] == 'volatile'
            hail = {m.name: m.metadata for m in reader.iter_metadata()}['hail']
            assert manifest_from_json(hail['hail.manifest']) == carried
            decoded += sum(1 for _ in reader.iter_decoded_messages())
    assert decoded == meta['message_count']
    # the wall time of sim time 0 (known from the sim's first demand on: in the last file surely)
    assert hail['hail.time.sim_zero_wall_ns'] == meta['custom_data']['hail.time.sim_zero_wall_ns']
    assert int(hail['hail.time.sim_zero_wall_ns']) > 1.7e18  # a wall time, ns since the epoch
    for node in ('sim', 'bridge', 'supervisor', 'recorder'):
        assert (out / 'params' / f'{node}.yaml').exists()
    # provenance survives a conversion (rosbags-convert to sqlite3 drops the custom data and the
    # MCAP metadata): the recorded supervisor/run_manifest message still carries the manifest, and
    # a report from the converted bag alone (no manifest.json beside it) has the same energies
    converted = tmp_path / 'converted'
    converted.mkdir()
    subprocess.run([str(Path(sys.executable).parent / 'rosbags-convert'), '--src', str(out / 'bag'),
                    '--dst', str(converted / 'bag'), '--dst-storage', 'sqlite3'], check=True, timeout=120)
    assert 'hail.manifest' not in bag_custom_data(converted / 'bag')
    (converted / 'run.json').write_text((out / 'run.json').read_text())
    from hail_supervisor.report import build_report, run_manifest
    assert run_manifest(converted) == carried
    again = json.loads((build_report(converted) / 'report.json').read_text())
    assert json.dumps(again['energy']) == json.dumps(e)  # the same messages, the same figures
    # the bridge counts its watchdog in the sim's I/O periods (the manifest's): the averaged
    # plant's 10 ms here
    assert '"io_period_s": 0.01' in (out / 'logs' / 'bridge.log').read_text()
    assert run['bridge']['demands'] >= 2000 and run['sim']['periods'] == 2000


def _emulator_control(out: Path, command: str) -> None:
    ready = wait_until(lambda: (out / 'bench.json').exists() and json.loads((out / 'bench.json').read_text()),
                       60, 'the emulator endpoints')
    port = ready['endpoints']['control']['tcp']
    with socket.create_connection(('127.0.0.1', port), timeout=5) as s:
        s.sendall(command.encode() + b'\n')


# An over-voltage is caught by whichever layer sees it first: the bridge's voltage limit
# (OVERVOLTAGE) or the supply's own OVP, which the bridge reports as an instrument fault.
# An under-voltage (the 5-cell test pack near 19.9 V drops to 14.4 V, 2.88 V a cell, below the
# 3.0 V limit) is the bridge's DEAD or the supervisor's cell-voltage limit, whichever sees it first.
@pytest.mark.parametrize('fault, health', [('EMUL:FAULT:OTEMP 47', ('OVERHEAT',)),
                                           ('EMUL:FAULT:OVOLT 22.5', ('OVERVOLTAGE', 'UNSPEC_FAILURE')),
                                           ('EMUL:FAULT:UVOLT 5.5', ('DEAD', 'below 3 V'))])
def test_injected_limit_violation_ends_in_the_safe_state_with_the_reason(node_process, tmp_path, fault,
                                                                          health):
    out = tmp_path / 'run'
    proc = hail_trial(node_process, out, '--bench', 'emulated', '--duration', '60')
    proc.wait_for_output(r'supervisor\.start', 120)
    wait_until(lambda: sim_started(out), 60, 'the sim to start')
    _emulator_control(out, fault)
    assert proc.wait_exit(240) == 3, proc.output_tail()  # a failed trial
    run, gone = children_gone(out)
    assert gone and run['outcome'] == 'failed'
    assert not _pids_alive(out)
    bridge_log = (out / 'logs' / 'bridge.log').read_text()
    assert any(h in bridge_log for h in health)
    md = (out / 'report' / 'report.md').read_text()
    assert any(h in md for h in health) and 'shutdown.bridge' in md
    events = [e for e in run['events'] if e[1] in ('limit.bridge_trip', 'limit.temperature',
                                                   'limit.cell_voltage')]
    assert events, run['events']


def test_a_stuck_loop_cannot_blind_the_supervisor(node_process, tmp_path):
    """#13 finding 1: the loop's readings freeze at 5 s (the bridge sees 20.08 V, 25 C from then
    on), the pack falls 7 V at 6 s. The independent logger sees it and the supervisor stops the trial
    on its reading; the injections are sent at their sim times and recorded."""
    out = tmp_path / 'run'
    # the bridge's own stuck-reading rule off (stuck_s 0): it trips at 15 s of sim time, and on
    # a slow machine the lockstep sim got there before the supervisor's wall-time reaction to the
    # logger (CI: 15.3 s); here only the independent logger can see the fault
    bench = yaml.safe_load((builtin_config_dir('benches') / 'emulated.yaml').read_text())
    bench['limits']['stuck_s'] = 0.0
    (tmp_path / 'emulated_no_stuck.yaml').write_text(yaml.safe_dump(bench))
    proc = hail_trial(node_process, out, '--bench', str(tmp_path / 'emulated_no_stuck.yaml'),
                      '--duration', '40',   # room for a slow reaction: it stops at about 12 s
                      '--inject', '5:EMUL:FAULT:STUCK ON', '--inject', '6:EMUL:FAULT:UVOLT 7')
    assert proc.wait_exit(240) == 3, proc.output_tail()
    run, gone = children_gone(out)
    assert gone and run['outcome'] == 'failed' and not _pids_alive(out)
    stuck, uvolt = run['injections']
    assert stuck['command'] == 'EMUL:FAULT:STUCK ON' and uvolt['command'] == 'EMUL:FAULT:UVOLT 7'
    assert 5.0 <= stuck['sent_sim_s'] < 5.5 and 6.0 <= uvolt['sent_sim_s'] < 6.5
    assert stuck['errors'] == [] and uvolt['errors'] == []
    kinds = {e[1]: e[2] for e in run['events']}
    # 13.08 V on five cells, 2.6 V a cell: the logger's cell voltage and its disagreement with the
    # loop (which still reads 20.08 V), two logger samples (4 s) after the fall
    assert 'limit.logger_cell_voltage' in kinds or 'limit.logger_mismatch' in kinds, run['events']
    assert run['reason'].startswith('the independent logger'), run['reason']
    assert 'readings stuck' not in run['reason'] and run['sim_time_s'] < 35.0   # 12.4 s quiet
    if 'limit.logger_mismatch' in kinds:
        assert 'disagree on the test-pack voltage: logger 13.0' in kinds['limit.logger_mismatch']


def test_a_load_left_shorted_is_cleared_before_its_input_goes_on(node_process, tmp_path):
    """#14: the emulated N3300A starts with INP:SHOR left on by a previous user (the run
    manifest's emulator section carries it to hail-bench). The trial completes; the emulator's
    own log of every input-on says the input was never on shorted, and on the bench's module."""
    out = tmp_path / 'run'
    proc = hail_trial(node_process, out, '--bench', 'emulated_scpi', '--duration', '5',
                      '--emulator-leftover', 'short')
    assert proc.wait_exit(240) == 0, proc.output_tail()
    run, gone = children_gone(out)
    assert gone and run['outcome'] == 'complete' and not _pids_alive(out)
    assert json.loads((out / 'manifest.json').read_text())['emulator']['load_leftover'] == 'short'
    load = json.loads((out / 'bench_state.json').read_text())['load']
    assert load['function'] == 'fixed' and not load['input_on']
    assert load['input_on_log'] and all(fn == 'fixed' and module == 1
                                        for _, _, fn, module in load['input_on_log'])
    # what the N3300A cannot set is said, not claimed: the bridge's configured line carries it
    assert '"unavailable": {"load": {"undervoltage_v": "no Von' in (out / 'logs' / 'bridge.log').read_text()


def test_a_trial_can_start_its_sim_pack_at_the_test_packs_open_circuit_voltage(node_process, tmp_path):
    """initial_soc_from: test_pack_ocv (a candidate's model started where the real pack is, not at a
    SOC of its own scale). The emulated pack starts at SOC 0.6 (--emulator-soc: the manifest's
    emulator.soc), the vehicle says 0.85: the bridge measures the pack's open-circuit voltage at
    activation, the sim starts where its cell reads it, and the report's Sim starts there too."""
    t = yaml.safe_load((builtin_config_dir('trials') / f'{TRIAL}.yaml').read_text())
    t.update(name='ocv_start', initial_soc_from='test_pack_ocv')
    trial = tmp_path / 'ocv_start.yaml'
    trial.write_text(yaml.safe_dump(t))
    out = tmp_path / 'run'
    proc = node_process([sys.executable, '-m', 'hail_supervisor.cli', 'trial', str(trial), '--out', str(out),
                         '--fidelity', 'averaged', '--no-progress', '--duration', '5',
                         '--emulator-soc', '0.6'],
                        name='hail-trial')
    assert proc.wait_exit(240) == 0, proc.output_tail()
    run = json.loads((out / 'run.json').read_text())
    assert run['outcome'] == 'complete', run['reason']
    assert json.loads((out / 'manifest.json').read_text())['emulator']['soc'] == 0.6
    start = run['sim']['initial_soc']
    assert start['source'] == 'test_pack_ocv' and start['vehicle_soc'] == 0.85
    assert start['soc'] == pytest.approx(0.6, abs=1e-3)
    assert not [e for e in run['events'] if 'soc_start' in e[1]]   # a measured start: none expected
    pack = json.loads((out / 'bench_state.json').read_text())['pack']   # the emulator's own state
    assert pack['soc'] < 0.6 and run['sim']['soc'] == pytest.approx(pack['soc'], abs=1e-3)
    # the Sim from the same start: from the vehicle's 0.85 the energies differ by the OCVs' ratio
    report = out / 'report'
    assert abs(json.loads((report / 'report.json').read_text())['energy']['err_HAIL_vs_Sim_pct']) < 0.05
    said = f"The sim pack started at SOC {start['soc']:.4f}, where its cell's"
    assert said in (report / 'report.md').read_text()


def test_ctrl_c_stops_safely_and_still_reports(node_process, tmp_path):
    out = tmp_path / 'run'
    proc = hail_trial(node_process, out, '--bench', 'emulated', '--duration', '120')
    wait_until(lambda: sim_started(out), 120, 'the sim to start')
    proc.send_signal(signal.SIGINT)
    assert proc.wait_exit(120) == 130, proc.output_tail()
    run, gone = children_gone(out)
    assert gone and run['outcome'] == 'interrupted'
    assert not _pids_alive(out)
    kinds = [e[1] for e in run['events']]
    assert kinds.index('operator.safe_stop') < kinds.index('shutdown.bridge') < kinds.index('shutdown.bag')
    assert (out / 'report' / 'report.md').exists()
    assert 'bag closed' in (out / 'logs' / 'recorder.log').read_text()


def test_killed_sim_is_restarted_from_its_snapshot_and_the_trial_completes(node_process, tmp_path):
    """Pure realtime run: kill the sim mid-trial; the supervisor reports it lost, the runner restarts
    it from the latest snapshot, and the trial ends exactly where an uninterrupted run ends."""
    trial = yaml.safe_load((builtin_config_dir('trials') / f'{TRIAL}.yaml').read_text())
    trial['limits'] = {'stale_after': '0.5 s', 'lost_after': '1.5 s'}
    path = tmp_path / 'trial.yaml'
    path.write_text(yaml.safe_dump(trial))
    out = tmp_path / 'run'
    proc = node_process([sys.executable, '-m', 'hail_supervisor.cli', 'trial', str(path), '--out', str(out),
                         '--fidelity', 'averaged', '--no-progress', '--bench', 'none', '--timing', 'realtime',
                         # what is tested is the restart: a late tick (a snapshot write on a loaded
                         # machine, about 1 start in 7 here) must not end this run (issue 15)
                         '--overrun-policy', 'continue',
                         '--duration', '12', '--snapshot-period', '1'], name='hail-trial')
    wait_until(lambda: len(list((out / 'snapshots').glob('snapshot_*.npz'))) >= 4, 60, 'four snapshots')
    sim_pid = wait_until(lambda: started_pids(out, 'sim'), 5, 'pid')[0]
    os.kill(sim_pid, signal.SIGKILL)
    assert proc.wait_exit(120) == 0, proc.output_tail()
    run = json.loads((out / 'run.json').read_text())
    assert run['outcome'] == 'complete' and run['restarts'] == 1
    assert run['sim']['resumed_from'] and run['sim']['periods'] == 1200
    # the restarted sim says where the trial started (the snapshot carries it), not where it resumed
    assert run['sim']['initial_soc'] == {'source': 'vehicle', 'soc': 0.85}
    from hail_sim.config import load_trial
    from hail_sim.vehicles import make_plant
    from hail_sim.sim_loop import SimLoop
    ref = SimLoop(make_plant(load_trial(path), 'averaged'), hail=False, duration_s=12.0)
    while ref.advance(100) is not None:
        pass
    assert run['sim']['charge_c'] == ref.energies()['charge_c']  # bit-identical to an unbroken run
    assert any(e[1] == 'limit.lost_sim' for e in run['events'])


def test_lost_bridge_fails_the_trial_without_hanging(node_process, tmp_path):
    out = tmp_path / 'run'
    proc = hail_trial(node_process, out, '--bench', 'emulated', '--duration', '120')
    wait_until(lambda: sim_started(out), 120, 'the sim to start')
    pid = started_pids(out, 'bridge')[0]  # active: the sim starts only after the bridge is
    os.kill(pid, signal.SIGKILL)  # a crash: no exit path runs (a real bench relies on its hardware trip)
    assert proc.wait_exit(120) == 3, proc.output_tail()
    run, gone = children_gone(out)
    assert gone and run['outcome'] == 'failed' and not _pids_alive(out)
    kinds = [e[1] for e in run['events']]
    assert 'limit.lost_bridge' in kinds or 'trial.sim_finished' in kinds
    assert 'shutdown.bag' in kinds and (out / 'report' / 'report.md').exists()
    # the killed bridge left the load on at its last setpoint: the runner put the bench in its safe
    # state from a process of its own (hail_hw_bridge.safe_state), read back; the emulator's own
    # state (its state file, written as it exited) is the truth
    gone_event = next(e for e in run['events'] if e[1] == 'runner.bridge_gone')
    assert gone_event[0] == 'OK' and 'safe state confirmed' in gone_event[2]
    assert 'load input off' in gone_event[2]
    final = json.loads((out / 'bench_state.json').read_text())
    assert final['load']['input_on'] is False and abs(final['load']['current_a']) < 0.01
    assert final['supply']['output_on'] is False


@pytest.mark.parametrize('args, limits, bench, message', [
    (('--duration', '300'), None, None, "--duration 300 s is longer than mission 'uuv_3kt_demo' (120 s)"),
    ((), {'temperature_max': 'hot'}, None, 'limits.temperature_max'),
    ((), {'test_pack_cells': 4}, None, 'limits.test_pack_cells: unknown key'),
    ((), {'cell_voltage_min': '4.3 V'}, None, 'cell_voltage_min must be below'),
    (('--domain', '102'), None, None, 'ROS domain 102 is out of range 0..101'),
    (('--namespace', 'rig2'), None, None, "namespace 'rig2' must be absolute"),
    (('--namespace', '/rig-2'), None, None, "token 'rig-2' may hold only letters"),
    # #13 finding 8: each of these ran "complete" (test_series 50 failed at activation)
    ((), {'temperature_max': '200 degC'}, None, 'limits.temperature_max: 200 degC is above cell cgr18650a'),
    ((), {'cell_voltage_max': '5.0 V'}, None, 'limits.cell_voltage_max: 5 V is above cell cgr18650a'),
    ((), {'temperature_max': '-300 degC'}, None,
     'limits.temperature_max: -300 degC is not above absolute zero'),
    ((), None, {'temperature': {'trip_c': 200.0}}, 'temperature.trip_c: 200 C is above cell cgr18650a'),
    ((), None, {'supply': {'voltage_v': 30.0, 'ovp_v': 31.0}}, 'supply.voltage_v: 30 V is above the highest'),
    # #14 point 3: a supply whose OVP may be a crowbar, straight across the pack
    ((), None, {'supply': {'connection': 'parallel'}},
     "supply: connection: parallel with supply dialect 'generic' (generic SCPI supply) is refused"),
    ((), None, {'test_series': 50}, 'limits.fault_low_v: 15 V is below the lowest voltage 150 V'),
    (('--inject', '500:EMUL:FAULT:STUCK ON'), None, None, 'T = 500 s is not within the run (120 s)'),
    (('--inject', '5:SOUR:VOLT 30'), None, None, "only the emulator's control commands (EMUL:...)"),
    (('--inject', 'soon:EMUL:FAULT:STUCK ON'), None, None, "T must be a number of sim seconds, got 'soon'"),
    (('--bench', 'none', '--inject', '5:EMUL:FAULT:STUCK ON'), None, None,
     '--inject needs an emulated bench'),
    (('--emulator-leftover', 'list'), None, None,
     '--emulator-leftover list: the hp6060b load persona models short, transient'),
])
def test_a_run_that_cannot_be_resolved_starts_nothing(node_process, tmp_path, args, limits, bench, message):
    """Everything is checked when the run manifest is resolved, before any process starts, and the
    message names the key."""
    trial = TRIAL
    if limits:
        data = yaml.safe_load((builtin_config_dir('trials') / f'{TRIAL}.yaml').read_text())
        data['limits'] = limits
        trial = tmp_path / 'trial.yaml'
        trial.write_text(yaml.safe_dump(data))
    bench_arg = 'emulated'
    if bench:
        b = yaml.safe_load((builtin_config_dir('benches') / 'emulated.yaml').read_text())
        for key, val in bench.items():
            b[key] = {**b[key], **val} if isinstance(val, dict) else val
        bench_arg = str(tmp_path / 'bench.yaml')
        Path(bench_arg).write_text(yaml.safe_dump(b))
    out = tmp_path / 'run'
    proc = node_process([sys.executable, '-m', 'hail_supervisor.cli', 'trial', str(trial), '--out', str(out),
                         '--bench', bench_arg, '--no-progress', *args], name='hail-trial')
    assert proc.wait_exit(60) == 2
    assert message in proc.output(), proc.output_tail()
    assert not out.exists()  # no run directory, no process


def test_the_params_a_trial_leaves_start_the_graph_by_hand(node_process, tmp_path):
    """docs/run.md, 'Starting the graph by hand': each node as `ros2 run` starts it (python -m
    <module> --ros-args --params-file <run>/params/<node>.yaml), from what a trial left, in the
    documented order: emulator, recorder, supervisor, sim (it waits for its readers and the
    bridge, nothing energized), bridge last (its first-command watchdog starts at activation)."""
    out = tmp_path / 'run'
    assert hail_trial(node_process, out, '--bench', 'emulated', '--duration', '3',
                      '--no-report').wait_exit(240) == 0
    # the same run directory again: the trial's outputs moved aside (the recorder wants a new bag)
    for name in ('bag', 'results', 'bench.json'):
        (out / name).rename(out / f'{name}.trial')
    params = out / 'params'
    assert all(str(out.resolve()) in v for v in yaml.safe_load(
        (params / 'bridge.yaml').read_text())['/**']['ros__parameters'].values() if isinstance(v, str)), \
        'the params name absolute paths'

    def node(module, name):
        return node_process([sys.executable, '-m', module, '--ros-args', '--params-file',
                             str(params / f'{name}.yaml')], name=name)

    emu = node_process([sys.executable, '-m', 'hail_hw_bridge.emulator', '--manifest',
                        str(out / 'manifest.json'), '--ready-file', str(out / 'bench.json'), '--no-pty'],
                       name='bench_emulator')
    wait_until(lambda: (out / 'bench.json').exists(), 60, 'the emulator ready file')
    rec = node('hail_supervisor.recorder_node', 'recorder')
    sup = node('hail_supervisor.supervisor_node', 'supervisor')
    sup.wait_for_output(r'supervisor\.start', 60)
    sim = node('hail_sim.sim_node', 'sim')
    sim.wait_for_output(r'trial .* periods', 120)  # built: now waiting for its readers
    bridge = node('hail_hw_bridge.bridge_node', 'bridge')
    assert sup.wait_exit(180) == 0, sup.output_tail() + sim.output_tail()
    assert sim.wait_exit(30) == 0 and rec.wait_exit(30) == 0
    result = json.loads((out / 'results' / 'sim.json').read_text())
    assert result['periods'] == 300 and 'mission duration reached' in result['reason']
    sent = 300 + result['demand_resends']  # an unanswered demand is sent again
    demands = [t for t, _, _, _ in read_bag(out / 'bag') if t == '/hail/sim/pack_current_demand']
    assert len(demands) == sent
    bridge.send_signal(signal.SIGINT)  # the supervisor left it inactive (load off)
    assert bridge.wait_exit(15) == 0
    info = json.loads((out / 'results' / 'bridge.json').read_text())
    assert info['demands'] == sent and info['demand_takes'] == {'pump': sent, 'executor': 0}
    assert emu.poll() is None


def test_a_bridge_shut_down_from_elsewhere_is_a_safe_stop(node_process, tmp_path, rclpy_node):
    """The supervisor follows /hail_bridge/transition_event: a lifecycle shutdown it did not ask
    for (here from another process, as `ros2 lifecycle set /hail_bridge shutdown`) fails the trial
    through the shutdown sequence; the bridge's process ends by itself."""
    from harness import spin_until
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState
    out = tmp_path / 'run'
    # in the test's domain (a trial leases its own by default), so this process can reach it
    proc = hail_trial(node_process, out, '--bench', 'emulated', '--duration', '120',
                      '--domain', os.environ['ROS_DOMAIN_ID'])
    wait_until(lambda: sim_started(out), 120, 'the sim to start')
    cli = rclpy_node.create_client(ChangeState, '/hail/hail_bridge/change_state')
    assert cli.wait_for_service(timeout_sec=10)
    fut = cli.call_async(ChangeState.Request(transition=Transition(id=Transition.TRANSITION_ACTIVE_SHUTDOWN)))
    assert spin_until(rclpy_node, lambda: fut.done() and fut.result(), 15, 'shutdown reply').success
    assert proc.wait_exit(120) == 3, proc.output_tail()
    run, gone = children_gone(out)
    assert gone and run['outcome'] == 'failed' and not _pids_alive(out)
    assert 'the bridge left active unasked: shutdown' in run['reason'], run['reason']
    kinds = [e[1] for e in run['events']]
    assert (kinds.index('limit.bridge_lifecycle') < kinds.index('shutdown.bridge')
            < kinds.index('shutdown.bag'))
    assert run['exit_codes']['bridge'] == 0 and run['bridge']['why'] == 'lifecycle shutdown'
    assert (out / 'report' / 'report.md').exists()


def test_only_the_supervisor_may_end_the_recording_or_stop_the_sim(node_process, tmp_path, rclpy_node):
    """#13 finding 7: any process could call every service (`/hail/recorder/close` from elsewhere
    ended the recording at 40.8 s). While the supervisor runs, the supervised services refuse a
    caller that is not the trial's; the trial goes on and its bag holds it to the end."""
    from harness import spin_until
    from std_srvs.srv import SetBool, Trigger

    from hail_supervisor.report import load_bag_series
    out = tmp_path / 'run'
    proc = hail_trial(node_process, out, '--bench', 'emulated', '--duration', '20',
                      '--domain', os.environ['ROS_DOMAIN_ID'])
    wait_until(lambda: sim_started(out), 120, 'the sim to start')
    # all three asked at once, right at the start: a sim that had discovered this client but not
    # yet the supervisor's node name obeyed sim/stop 24 ms into the run (and never answered the
    # pause); started by hail trial, its services refuse outsiders from the first moment
    futures = {}
    for name, srv, req in (('/hail/recorder/close', Trigger, Trigger.Request()),
                           ('/hail/sim/stop', Trigger, Trigger.Request()),
                           ('/hail/sim/pause', SetBool, SetBool.Request(data=True))):
        cli = rclpy_node.create_client(srv, name)
        assert cli.wait_for_service(timeout_sec=10), name
        futures[name] = cli.call_async(req)
    spin_until(rclpy_node, lambda: all(f.done() for f in futures.values()), 60, 'the three replies')
    replies = {name: f.result() for name, f in futures.items()}
    for name, reply in replies.items():
        assert not reply.success and reply.message.startswith(f'refused: {name} answers only'), (name, reply)
    # #13 finding 11: another trial's supervisor in this namespace of the domain (on another
    # machine: one machine's leases refuse it) publishes its events here too; every event names
    # its run, and this run's record keeps its own
    from hail_msgs_py import records as r
    from hail_msgs_py.ros import RecordPublisher
    other = RecordPublisher(rclpy_node, 'events')
    spin_until(rclpy_node, lambda: other.subscription_count() >= 2, 10, 'the runner and recorder')
    other.publish(r.DiagnosticsReport(1, (r.StatusEntry(r.Level.ERROR, 'limit.temperature', 'not this run',
                                                        'hail_supervisor', (('run_id', 'another0run'),)),)))
    assert proc.wait_exit(240) == 0, proc.output_tail()
    run, gone = children_gone(out)
    assert gone and run['outcome'] == 'complete' and 'mission duration reached' in run['reason']
    s = load_bag_series(out / 'bag')
    assert s['t'][-1] >= 19.9  # recorded to the end
    # and the supervisor's own calls were served: it closed the bag (shutdown.bag) after the sim
    kinds = [e[1] for e in run['events']]
    assert kinds.index('shutdown.sim') < kinds.index('shutdown.bag')
    assert 'not this run' not in json.dumps(run['events'])
    assert 'not this run' not in (out / 'report' / 'report.md').read_text()
    assert sum(1 for e in s['events'] if e[1].message == 'not this run') == 1  # recorded: on the topic
    own = load_bag_series(out / 'bag', run_id=run['run_id'])['events']
    assert own and not any(e[1].message == 'not this run' for e in own)


def test_an_outcome_says_how_many_exchanges_were_missed():
    """#15 finding 4: a realtime trial ended 'complete' with 379 missed exchanges unsaid. The
    reason carries them (run.json, the exit line), and defines them."""
    from hail_supervisor.trial import missed_exchanges_text
    text = missed_exchanges_text({'missed_exchanges': 379, 'periods': 12001})
    assert text == ('; 379 of 12001 exchanges missed (3.2 %): the sim ran those periods on the '
                    'last bench voltage it had')
    assert missed_exchanges_text({'missed_exchanges': 0, 'periods': 12001}) == ''
    assert missed_exchanges_text(None) == '' and missed_exchanges_text({}) == ''
    held = {'missed_exchanges': 0, 'periods': 6001,
            'lateness': {'held_periods': 12, 'charge_error_pct': 0.008152}}
    assert missed_exchanges_text(held) == ('; 12 periods run late on the set point the load held '
                                           '(lateness charge error 0.0082 %)')
    held['lateness']['held_periods'] = 1
    assert missed_exchanges_text(held).startswith('; 1 period run late on')
