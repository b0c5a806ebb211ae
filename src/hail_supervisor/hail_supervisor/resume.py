"""`hail trial --resume RUN_DIR`: whether a run directory can be continued, and from where (no rclpy).

A trial whose runner died (SIGKILL, power loss) leaves its run directory: manifest.json, run.json
(outcome `running`, or whatever the runner last wrote), processes.json, bag/ and snapshots/. The
children have ended with it (hail_msgs_py.lifeline). Resuming continues that run, in that
directory, with that manifest (never resolved again), from its last complete snapshot.

A snapshot is complete when it was written whole under its name (SnapshotStore: temporary file,
fsync, rename), every member reads back with its zip CRC-32 intact, its schema and configuration
hash are the manifest's, it holds the bridge's and the emulator's state where the bench is in the
loop (lockstep HAIL), and the bag has recorded the trial up to it (in lockstep the sim takes a
snapshot only once the recorder has the state up to it; a power loss can still lose the
recorder's open segment, and then an earlier snapshot is the last one the record reaches). The
newest snapshot must be readable: a damaged one is refused by name, not passed over.

Refused: a run that ended `complete`; one whose runner or any child in processes.json is still
alive; a realtime HAIL run (below); a run with `--inject` faults (the fault campaign judges a fault
against one uninterrupted run).

Realtime HAIL is not resumed. The bench sat idle through the gap: a real pack relaxed (its
polarisation decayed) and its temperature drifted, so the snapshot's twin and the loop's last
bench voltage no longer describe it; continuing from the snapshot would run the plant on a
battery state the pack no longer has. Resuming would need the twin re-initialised from the pack
read back (voltage at rest, temperature) and the SOC carried over, which the sim does not do; so
it is refused with that reason, as a lost sim in realtime is not restarted either.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from hail_msgs_py.configio import ConfigError
from hail_msgs_py.lifeline import hail_process_alive
from hail_msgs_py.manifest import EMULATOR_START_SOC, MANIFEST_FILE, RunManifest, load_manifest
from hail_msgs_py.snapshot import SnapshotError, load_snapshot, read_json_member


class ResumeError(ValueError):
    """A run directory that cannot be resumed; the message names why."""


@dataclass
class ResumePlan:
    run_dir: Path
    manifest: RunManifest
    previous: dict  # run.json as the last attempt left it
    snapshot: Path
    snapshot_sim_s: float
    killed_at_sim_s: float  # how far the last attempt's sim got (its result; else the bag's record)
    paused_since_ns: int  # when the bench was last driven (wall ns; 0: unknown)
    notes: list[str] = field(default_factory=list)  # what the choice of snapshot passed over
    previous_pids: list[dict] = field(default_factory=list)  # processes.json: every process started so far

    @property
    def attempt(self) -> int:
        """This attempt's number (the first run was attempt 0)."""
        return len(self.previous.get('attempts', [])) + 1


def lockstep_bench(m: RunManifest) -> bool:
    """Lockstep HAIL: every snapshot holds the bridge's and the emulator's state."""
    return m.timing.mode == 'hail' and m.timing.timing == 'lockstep'


def checked_snapshot(path: Path, m: RunManifest) -> dict:
    """The metadata of snapshot ``path`` if the run can continue from it, else ResumeError naming
    the file and what is wrong with it."""
    try:
        arrays, meta = load_snapshot(path, expect_config_hash=m.trial.config_hash)
    except SnapshotError as e:
        raise ResumeError(str(e)) from None
    if lockstep_bench(m):
        try:
            state = read_json_member(arrays, 'bridge_state')
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise ResumeError(f'{path}: its bridge state does not read ({e})') from None
        if not state:
            raise ResumeError(f'{path} holds no bridge state: the lockstep bench cannot continue from it')
    return meta


def plan_resume(run_dir: str | Path) -> ResumePlan:
    """Checks that ``run_dir`` can be resumed and chooses the snapshot; ResumeError if not."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise ResumeError(f'--resume {run_dir}: no such run directory')
    try:
        m = load_manifest(run_dir / MANIFEST_FILE)
    except ConfigError as e:
        raise ResumeError(f'--resume {run_dir}: {e}') from None
    try:
        previous = json.loads((run_dir / 'run.json').read_text())
    except FileNotFoundError:
        raise ResumeError(f'--resume {run_dir}: no run.json (not a run directory of hail trial)') from None
    except json.JSONDecodeError as e:
        raise ResumeError(f'--resume {run_dir}: run.json does not read ({e})') from None
    outcome = previous.get('outcome')
    if outcome == 'complete':
        raise ResumeError(f'--resume {run_dir}: the trial ended complete ({previous.get("reason", "")}): '
                          'nothing to resume')
    pid = previous.get('runner_pid')
    if outcome == 'running' and pid and hail_process_alive(pid):
        raise ResumeError(f'--resume {run_dir}: its runner (pid {pid}) is still running')
    try:
        procs = json.loads((run_dir / 'processes.json').read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        procs = []
    alive = [f'{p["name"]} (pid {p["pid"]})' for p in procs if hail_process_alive(p['pid'])]
    if alive:
        raise ResumeError(f'--resume {run_dir}: processes of the run are still alive: {", ".join(alive)} '
                          '(processes.json); they must be gone before the run continues')
    if m.timing.mode == 'hail' and m.timing.timing == 'realtime':
        raise ResumeError(
            f'--resume {run_dir}: a realtime HAIL trial cannot be resumed: the pack sat idle through the '
            'gap (relaxed, its temperature drifted), so the snapshot\'s twin and bench voltage no longer '
            'describe it; start a new trial (resuming needs lockstep on the emulated bench)')
    if previous.get('injections'):
        raise ResumeError(f'--resume {run_dir}: the run has --inject faults: a fault is judged against '
                          'one uninterrupted run; start it again')
    snaps = sorted((run_dir / 'snapshots').glob('snapshot_*.npz'))
    if not snaps:
        raise ResumeError(f'--resume {run_dir}: no snapshot in {run_dir / "snapshots"} to resume from '
                          '(the trial needs --snapshot-period, and its first snapshot taken)')
    recorded_to, paused_since = recorded_extent(run_dir / 'bag', m)
    # the last attempt's sim and bridge write their results as they end (a killed runner's too: the
    # lifeline's SIGTERM), after the last exchange: the bench has been idle since the later of
    # them; the sim's says how far it got (the recorder can be behind it). A power loss leaves
    # neither (or an older attempt's, older than the bag's last exchange)
    reached = recorded_to
    for name in ('sim', 'bridge'):
        path = run_dir / 'results' / f'{name}.json'
        if path.exists():
            paused_since = max(paused_since, path.stat().st_mtime_ns)
    try:
        sim = json.loads((run_dir / 'results' / 'sim.json').read_text())
        reached = max(reached, float(sim['sim_time_s']))
    except (FileNotFoundError, json.JSONDecodeError, KeyError, TypeError, ValueError):
        pass
    notes = []
    for i in range(len(snaps) - 1, -1, -1):
        try:
            meta = checked_snapshot(snaps[i], m)
        except ResumeError as e:
            if i == len(snaps) - 1:  # the newest: damaged is not passed over unsaid
                before = f' to resume from the one before it ({snaps[i - 1].name})' if i else ''
                raise ResumeError(f'--resume {run_dir}: cannot resume from the newest snapshot: {e}; move '
                                  f'it out of {run_dir / "snapshots"}{before}') from None
            raise
        t = float(meta['sim_time_s'])
        if m.timing.mode == 'hail' and not t <= recorded_to + m.timing.io_period_s * 1.5:
            # the bag ends before it (the recorder's open segment lost): an earlier one
            notes.append(f'{snaps[i].name} (sim {t:.3f} s) passed over: the bag holds the trial only '
                         f'up to sim {recorded_to:.3f} s')
            continue
        if t >= m.timing.duration_s - 0.5 * m.timing.io_period_s:
            raise ResumeError(f'--resume {run_dir}: its newest snapshot {snaps[i].name} is at the end of '
                              f'the trial ({t:g} s): nothing left to run; `hail report {run_dir}` reports '
                              'what was recorded')
        return ResumePlan(run_dir, m, previous, snaps[i].resolve(), t, max(reached, t), paused_since,
                          notes, procs)
    raise ResumeError(f'--resume {run_dir}: no snapshot the bag reaches ({"; ".join(notes)})')


def recorded_extent(bag: Path, m: RunManifest) -> tuple[float, int]:
    """(the sim time the bag's loop record reaches, s; the wall time of its newest loop message,
    ns): from the demands in HAIL, the sim's pack state in a pure run, in the newest segment that
    holds any (only that one is read: a long trial's bag is large; after an earlier rewind it is
    the current branch's reach). (-inf, 0) for a bag with none, or none at all."""
    from hail_hw_bridge.cdr import decode_battery_loop
    from rosbags.rosbag2.storage_mcap import McapReader, ReaderError

    from hail_msgs_py import contract
    from .bag import _load_metadata
    key = 'pack_current_demand' if m.timing.mode == 'hail' else 'sim_pack_state'
    topic = contract.TOPICS[key].full_name(m.ros.namespace)
    if not (bag / 'metadata.yaml').exists():
        return -math.inf, 0
    for rel in reversed(_load_metadata(bag).get('relative_file_paths') or []):
        reader = McapReader(bag / rel)
        try:
            reader.open()
            conns = [c for c in reader.connections if c.topic == topic]
            newest, log_ns = -math.inf, 0
            for _, t_ns, raw in reader.messages(connections=conns):
                newest = max(newest, decode_battery_loop(raw)[0] * 1e-9)
                log_ns = max(log_ns, t_ns)
        except ReaderError as e:  # a listed segment was whole when it was listed: the disk since
            raise ResumeError(f'{bag / rel}: the bag segment does not read ({e})') from None
        finally:
            if reader.bio is not None:  # open() closes it itself on a bad file
                reader.close()
        if math.isfinite(newest):
            if m.timing.mode == 'hail':
                newest += m.timing.io_period_s  # demand j is stamped at its period's start: the plant ran on
            return newest, log_ns
    return -math.inf, 0


# the options of `hail trial` that resolve a run: with --resume they come from the manifest, and
# one given must say the same (option -> what it is in the manifest)
def _manifest_options(m: RunManifest, previous: dict) -> dict:
    emu = m.emulator
    return {
        'trial': (m.trial.name, m.trial.source),
        'bench': (previous.get('bench'), m.bench.name if m.bench else 'none',
                  m.bench.source if m.bench else 'none'),
        'timing': (m.timing.timing,),
        'duration': (m.timing.duration_s,),
        'fidelity': (m.timing.fidelity,),
        'imperfections': (emu.imperfections if emu else 'ideal',),
        'latency': (emu.latency_s if emu else 0.0,),
        'seed': (emu.seed if emu else 1,),
        'emulator_leftover': (emu.load_leftover if emu else 'fixed',),
        'emulator_soc': (emu.soc if emu else EMULATOR_START_SOC,),
        'snapshot_period': (m.timing.snapshot_period_s,),
        'overrun_policy': (m.timing.overrun_policy,),
        'block': (m.timing.block_samples,),
        'namespace': (m.ros.namespace,),
        # a leased domain was no choice of the trial's: a resumed run leases one again (any --domain)
        **({} if m.ros.domain_leased else {'domain': (m.ros.domain_id,)}),
    }


def contradictions(plan: ResumePlan, given: dict) -> list[str]:
    """The options given with --resume (dest -> value) that the run's manifest contradicts."""
    allowed = _manifest_options(plan.manifest, plan.previous)
    out = []
    for dest, value in sorted(given.items()):
        if dest == 'inject' and value:
            out.append('--inject: a resumed run takes no new faults')
        elif dest == 'out' and value is not None and Path(value).resolve() != plan.run_dir.resolve():
            out.append(f'--out {value}: the resumed run stays in {plan.run_dir}')
        elif dest in allowed and value is not None and not _same(value, allowed[dest]):
            want = allowed[dest][-1] if dest != 'bench' else allowed[dest][1]
            out.append(f'--{dest.replace("_", "-")} {value}: the run has {want}')
    return out


def _same(value, choices: tuple) -> bool:
    """``value`` (as given) is one of ``choices``: the same number, name, or file."""
    for c in choices:
        if c is None:
            continue
        if isinstance(c, (int, float)) and not isinstance(c, bool):
            try:
                if math.isclose(float(value), float(c), rel_tol=1e-12, abs_tol=1e-12):
                    return True
            except (TypeError, ValueError):
                pass
        elif str(value) == str(c) or (Path(str(c)).is_file()
                                      and Path(str(value)).resolve() == Path(str(c)).resolve()):
            return True
    return False
