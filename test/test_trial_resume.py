"""A trial outlives its runner (#15 point 8): `hail trial --resume RUN_DIR` continues a run whose
runner was SIGKILLed from its last complete snapshot, into the same run directory (its bag continued
beside the old segments), and ends as the uninterrupted trial does; and what cannot be resumed is
refused by name, before anything starts."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from harness import wait_until, write_run_manifest
from test_lockstep_snapshots import KEYS, _trial
from test_recorder import DEMAND, DEMAND_NAME, _demand_cdr
from test_runner_faults import bench_state
from test_trial import _pids_alive, started_pids

from hail_msgs_py.manifest import load_manifest
from hail_msgs_py.snapshot import SnapshotStore, json_member
from hail_supervisor.bag import SegmentedBagWriter, read_bag
from hail_supervisor.report import load_bag_series, rewind_cut
from hail_supervisor.resume import ResumeError, plan_resume

TRIAL = 'uuv_lwv_3kt_hail_demo'


def hail(*args, timeout=120):
    return subprocess.run([sys.executable, '-m', 'hail_supervisor.cli', *args], capture_output=True,
                          text=True, timeout=timeout)


def test_a_trial_whose_runner_is_killed_resumes_and_ends_as_the_uninterrupted_one(node_process, tmp_path):
    """The done-when test. Lockstep on the emulated bench is deterministic (the seed preset's noise
    included) and a snapshot holds the whole state (plant, loop, bridge, emulator): so the resumed
    trial's figures are compared for equality, not within a tolerance; the killed-sim restart
    (test_lockstep_snapshots) holds to the same."""
    t0 = time.monotonic()
    ref_out = tmp_path / 'ref'
    ref = _trial(node_process, TRIAL, ref_out, 'hail-trial-ref', duration_s=20)
    assert ref.wait_exit(240) == 0, ref.output_tail()
    ref_run = json.loads((ref_out / 'run.json').read_text())
    ref_report = json.loads((ref_out / 'report' / 'report.json').read_text())
    wall_ref = time.monotonic() - t0

    out = tmp_path / 'run'
    runner = _trial(node_process, TRIAL, out, 'hail-trial', duration_s=20)
    # past the snapshot at 6 s: the killed attempt runs on after its last snapshot (the overlap)
    wait_until(lambda: (out / 'bench_state.json').exists() and bench_state(out)['pack']['t_s'] > 7.0,
               120, 'seven seconds of the trial')
    assert json.loads((out / 'run.json').read_text())['runner_pid'] == runner.pid
    os.kill(runner.pid, signal.SIGKILL)
    assert runner.wait_exit(10) == -signal.SIGKILL
    wait_until(lambda: not _pids_alive(out), 60, 'every child of the killed runner (processes.json) to exit')
    first = started_pids(out)
    before = {p.name: p.stat().st_size for p in (out / 'bag').glob('*.mcap')}
    assert before and json.loads((out / 'run.json').read_text())['outcome'] == 'running'

    t_resume = time.monotonic()
    resumed = node_process([sys.executable, '-m', 'hail_supervisor.cli', 'trial', '--resume', str(out),
                            '--no-progress'], name='hail-trial-resume')
    assert resumed.wait_exit(240) == 0, resumed.output_tail()
    wall_resume = time.monotonic() - t_resume
    assert not _pids_alive(out) and len(started_pids(out)) == 2 * len(first)
    run = json.loads((out / 'run.json').read_text())
    assert run['outcome'] == 'complete' and run['resumes'] == 1 and run['restarts'] == 0, run['reason']
    assert run['runner_pid'] == resumed.pid and run['attempt'] == 1
    (killed,) = run['attempts']
    assert run['run_id'] == killed['run_id'] == load_manifest(out).run_id  # the same run, its manifest
    assert killed['outcome'] == 'runner died' and killed['runner_pid'] == runner.pid
    assert killed['sim']['reason'] == 'interrupted (SIGINT/SIGTERM)'  # the lifeline's SIGTERM
    (rewind,) = run['rewinds']
    assert rewind['kind'] == 'resume' and rewind['snapshot'].startswith('snapshot_')
    # the overlap: what the killed attempt ran after its last snapshot. It can be none: the kill
    # landed between a snapshot and the next demand (CI on a loaded machine: 8.0 and 8.0)
    assert 6.0 <= rewind['sim_time_s'] <= rewind['reached_sim_s'] <= 20.0
    overlap = rewind['reached_sim_s'] > rewind['sim_time_s']
    # the killed sim's own figure (its periods x the I/O period, rounded differently on the way)
    assert rewind['reached_sim_s'] == pytest.approx(killed['sim']['sim_time_s'], abs=1e-9)
    assert rewind['pause_s'] > 0 and rewind['paused_from_utc'] < rewind['paused_to_utc']
    kinds = [e[1] for e in run['events']]
    assert kinds.index('runner.resume') < kinds.index('runner.resume.running')
    assert kinds.count('supervisor.start') == 2  # both attempts' events
    assert run['wall_s'] == pytest.approx(killed['wall_s'] + run['attempt_wall_s'])
    # the whole trial's figures, from the resumed sim's result: bit-identical
    assert run['sim']['resumed_from'].endswith(rewind['snapshot']) and run['sim']['periods'] == 2000
    for k in KEYS:
        assert run['sim'][k] == ref_run['sim'][k], k
    # the bag: the old segments untouched, new ones beside them
    after = {p.name: p.stat().st_size for p in (out / 'bag').glob('*.mcap')}
    assert {k: after[k] for k in before} == before and len(after) > len(before)
    # the report reads every segment in order, the overlap dropped: the whole trial, once
    report = json.loads((out / 'report' / 'report.json').read_text())
    assert report['energy']['sim_time_s'] == 20.0
    assert report['recorded_exchanges'] == report['answered_exchanges'] == 2000
    assert report['rewound_messages'] > 0 or not overlap
    # the last sim and bridge count from the resume: no published figure set against the whole bag
    assert all(c['published'] is None for c in report['messages'] if c['topic'].startswith('/hail/'))
    for table, keys in (('energy', ('E_HAIL_Wh', 'E_Sim_Wh')), ('charge', ('Q_HAIL_C', 'Q_measured_C'))):
        for k in keys:
            assert report[table][k] == ref_report[table][k], (table, k)
    # the logger: the bridge reads it on a wall-time thread (every 2 s), so how many of its samples
    # a lockstep run gets before the end is the wall clock's (the uninterrupted run once had 7 of
    # 9); each one recorded is counted once, and the same in both runs
    logs = [load_bag_series(d / 'bag', '/hail', r['run_id'], r['rewinds'])['logger']
            for d, r in ((out, run), (ref_out, ref_run))]
    assert len(np.unique(logs[0][:, 0])) == len(logs[0]) >= 3
    common = min(len(lg) for lg in logs)
    assert np.array_equal(logs[0][:common], logs[1][:common])
    md = (out / 'report' / 'report.md').read_text()
    assert 'Outcome: **complete**' in md and 'resumes: 1' in md and '## Interruptions' in md
    # a run that ended complete is not resumed again
    again = hail('trial', '--resume', str(out))
    assert again.returncode == 2 and 'the trial ended complete' in again.stderr, again.stderr
    print(f"E_HAIL {report['energy']['E_HAIL_Wh']!r} Wh "
          f"(uninterrupted {ref_report['energy']['E_HAIL_Wh']!r}); "
          f"resumed from sim {rewind['sim_time_s']:g} s, killed at {rewind['reached_sim_s']:g} s, "
          f"{report['rewound_messages']} overlap messages dropped; bench paused {rewind['pause_s']:.1f} s; "
          f"wall: uninterrupted {wall_ref:.1f} s, resumed attempt {wall_resume:.1f} s")


# -- what cannot be resumed, named before anything starts ------------------------------------------

def _run_dir(tmp_path: Path, outcome='running', timing='lockstep', snapshots=(2.0, 4.0), bridge_state=True,
             **run_json) -> Path:
    run = tmp_path / 'run'
    run.mkdir()
    m = load_manifest(write_run_manifest(run / 'manifest.json', TRIAL, bench='emulated', timing=timing,
                                         fidelity='averaged', duration_s=20.0, snapshot_period_s=2.0))
    (run / 'run.json').write_text(json.dumps({'outcome': outcome, 'reason': 'x', 'runner_pid': None,
                                              'bench': 'emulated', **run_json}))
    (run / 'processes.json').write_text('[]')
    store = SnapshotStore(run / 'snapshots')
    for t in snapshots:
        arrays = {'X': np.zeros(4)}
        if bridge_state:
            arrays['bridge_state'] = json_member({'core': {'last_stamp': 0}})
        store.save(arrays, step_index=round(t * 1000), sim_time_s=t, config_hash=m.trial.config_hash)
    with SegmentedBagWriter(run / 'bag') as w:  # the trial recorded up to sim 3 s
        w.add_topic(DEMAND_NAME, DEMAND.msg_type, DEMAND.qos)
        for i in range(300):
            w.write(DEMAND_NAME, 1_000 + i, _demand_cdr(i * 10))  # stamps 0 .. 2.99 s
    return run


def test_resume_chooses_the_last_snapshot_the_record_reaches(tmp_path):
    """A power loss can lose the recorder's open segment: a snapshot later than the bag's last
    exchange would leave a hole in the record, so the newest one the bag reaches is taken."""
    plan = plan_resume(_run_dir(tmp_path))
    assert plan.snapshot.name == 'snapshot_00000000000000002000.npz' and plan.snapshot_sim_s == 2.0
    assert plan.killed_at_sim_s == pytest.approx(3.0) and plan.paused_since_ns == 1_299
    assert plan.notes == ['snapshot_00000000000000004000.npz (sim 4.000 s) passed over: the bag holds '
                          'the trial only up to sim 3.000 s']


@pytest.mark.parametrize('case, expect', [
    ('complete', 'the trial ended complete (x): nothing to resume'),
    ('realtime', 'a realtime HAIL trial cannot be resumed: the pack sat idle through the gap'),
    ('no snapshot', 'to resume from (the trial needs --snapshot-period'),
    ('no bridge state', 'snapshot_00000000000000004000.npz holds no bridge state'),
    ('damaged', 'snapshot_00000000000000004000.npz: not a readable snapshot (BadZipFile'),
    ('injections', 'the run has --inject faults'),
])
def test_what_cannot_be_resumed_is_named(tmp_path, case, expect):
    kw = {'complete': {'outcome': 'complete'}, 'realtime': {'timing': 'realtime'},
          'no snapshot': {'snapshots': ()}, 'no bridge state': {'bridge_state': False},
          'injections': {'injections': [{'at_s': 1.0, 'command': 'EMUL:FAULT:STUCK ON'}]}}.get(case, {})
    run = _run_dir(tmp_path, **kw)
    if case == 'damaged':  # the newest, truncated: named, with the way on
        snap = run / 'snapshots' / 'snapshot_00000000000000004000.npz'
        snap.write_bytes(snap.read_bytes()[:200])
    with pytest.raises(ResumeError) as e:
        plan_resume(run)
    assert expect in str(e.value), str(e.value)
    if case == 'damaged':
        assert 'move it out of' in str(e.value) and 'snapshot_00000000000000002000.npz' in str(e.value)


def test_a_run_with_live_processes_or_contradicting_options_is_refused(tmp_path):
    run = _run_dir(tmp_path)
    # a process of the run still alive (its command line names hail, as every node's does)
    live = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)', 'hail_sim.sim_node'])
    try:
        (run / 'processes.json').write_text(json.dumps([{'name': 'sim', 'pid': live.pid}]))
        res = hail('trial', '--resume', str(run))
        assert res.returncode == 2 and f'still alive: sim (pid {live.pid})' in res.stderr, res.stderr
        (run / 'processes.json').write_text('[]')
        (run / 'run.json').write_text(json.dumps({'outcome': 'running', 'runner_pid': live.pid}))
        res = hail('trial', '--resume', str(run))
        assert res.returncode == 2 and f'its runner (pid {live.pid}) is still running' in res.stderr
    finally:
        live.kill()
        live.wait()
    (run / 'run.json').write_text(json.dumps({'outcome': 'running', 'runner_pid': live.pid,
                                              'bench': 'emulated'}))
    # options are the manifest's: one that says otherwise is named; one that agrees is accepted
    res = hail('trial', TRIAL, '--resume', str(run), '--duration', '30', '--timing', 'lockstep',
               '--imperfections', 'seed', '--out', str(tmp_path / 'elsewhere'), '--bench', 'emulated',
               '--snapshot-period', '2', '--fidelity', 'averaged', '--no-progress')
    assert res.returncode == 2 and 'options that contradict its manifest' in res.stderr, res.stderr
    assert ('--duration 30.0: the run has 20.0; --imperfections seed: the run has ideal; --out '
            f'{tmp_path / "elsewhere"}: the resumed run stays in {run}') in res.stderr, res.stderr
    assert not any(f'--{o}' in res.stderr for o in ('timing', 'bench', 'snapshot-period', 'fidelity'))
    assert not (tmp_path / 'elsewhere').exists()
    assert hail('trial').returncode == 2  # neither a trial nor --resume


def test_a_continued_bag_keeps_its_segments_and_sets_the_unfinished_one_aside(tmp_path):
    """As a killed recorder leaves a bag (a power loss: its open segment unfinished in .partial),
    the resumed recorder adds segments after it: the old ones listed and counted as they were, the
    unfinished one kept aside and never listed, the bag's description (custom data) its start's."""
    bag = tmp_path / 'bag'
    w = SegmentedBagWriter(bag, custom_data={'hail.time.sim_zero_wall_ns': '5', 'hail.software_version': 'a'})
    w.add_topic(DEMAND_NAME, DEMAND.msg_type, DEMAND.qos)
    for i in range(10):
        w.write(DEMAND_NAME, 1_000 + i, _demand_cdr(i))
    w.flush()  # bag_0 closed and listed
    w.write(DEMAND_NAME, 2_000, _demand_cdr(99))  # bag_1 open: the writer dies with it
    assert (bag / '.partial' / 'bag_1').is_dir()
    w2 = SegmentedBagWriter(bag, custom_data={'hail.time.sim_zero_wall_ns': '7', 'hail.namespace': '/hail'},
                            append=True)
    w2.add_topic(DEMAND_NAME, DEMAND.msg_type, DEMAND.qos)
    assert w2.counts == {DEMAND_NAME: 10}
    for i in range(5):
        w2.write(DEMAND_NAME, 3_000 + i, _demand_cdr(i + 50))
    w2.close()
    assert sorted(p.name for p in bag.glob('*.mcap')) == ['bag_0.mcap', 'bag_2.mcap']
    assert (bag / '.partial.1' / 'bag_1').is_dir() and not (bag / '.partial').exists()
    import yaml
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['relative_file_paths'] == ['bag_0.mcap', 'bag_2.mcap'] and meta['message_count'] == 15
    assert meta['custom_data'] == {'hail.time.sim_zero_wall_ns': '5', 'hail.software_version': 'a',
                                   'hail.namespace': '/hail'}
    assert [t for _, _, t, _ in read_bag(bag)] == [*range(1_000, 1_010), *range(3_000, 3_005)]
    with pytest.raises(FileExistsError):
        SegmentedBagWriter(bag)  # without append a bag is never written over


def test_a_later_rewind_to_an_earlier_snapshot_cuts_every_branch_before_it():
    """Rewinds at wall 100 (to sim 8 s) and 200 (to sim 6 s): what was recorded before 100 is cut
    from 6 s (the later rewind went back further), between them from 6 s, after 200 nothing."""
    cut = rewind_cut([{'wall_ns': 200, 'sim_time_s': 6.0}, {'wall_ns': 100, 'sim_time_s': 8.0}])
    assert cut(50) == cut(150) == 6_000_000_000 and cut(250) == float('inf')
    only = rewind_cut([{'wall_ns': 100, 'sim_time_s': 8.0}])
    assert only(99) == 8_000_000_000 and only(100) == float('inf')
