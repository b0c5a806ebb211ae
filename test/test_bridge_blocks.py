"""Block-streamed realtime on the bridge (#15 point 6): BridgeCore.step_block against the bench
emulator's buffered DAQ (AOUT:BLOCK / AIN:BLOCK?), every per-sample check applied, a trip
mid-block going to the safe state; the BlockPlayer's timed loop."""

from __future__ import annotations

import json
import time

import pytest

from hail_hw_bridge.config import load_bench
from hail_hw_bridge.core.block_player import BlockPlayer
from hail_hw_bridge.core.bridge_core import GOOD, OVERHEAT, UNSPEC_FAILURE, BridgeCore, CoreSettings
from hail_hw_bridge.core.build import build_instruments
from hail_hw_bridge.core.scaling import PackScaling
from hail_hw_bridge.emulator.launcher import EmulatorProcess
from hail_msgs_py import records as r

T_NS = 1_000_000   # 1 kHz sampling
B = 10


@pytest.fixture(scope='module')
def emu(tmp_path_factory):
    ready = tmp_path_factory.mktemp('emu') / 'ready.json'
    with EmulatorProcess(['--ready-file', str(ready), '--imperfections', 'ideal']) as e:   # realtime
        e.endpoints_json = json.loads(ready.read_text())
        yield e


@pytest.fixture
def core(emu):
    emu.control('EMUL:FAULT:CLEAR')
    emu.control('EMUL:FAULT:OTEMP 25')
    bench = load_bench('emulated')
    inst = build_instruments(bench, emu.endpoints_json, lockstep=False)
    s = CoreSettings.from_bench(bench, T_NS * 1e-9, lockstep=False)
    s.block_samples = B
    c = BridgeCore(s, PackScaling(7, 111), inst)
    c.configure()
    c.activate()
    yield c
    c.shutdown()
    assert emu.load_state()[0] is False


def _blocks(n, first_stamp=0, current_a=222.0):
    for k in range(n):
        yield [(first_stamp + (k * B + i) * T_NS, current_a) for i in range(B)]


def test_step_block_plays_a_buffer_and_judges_every_sample(core, emu):
    assert core.plays_blocks
    t_emu0 = float(emu.control('EMUL:TIME?'))
    out = []
    for demands in _blocks(30):
        out += core.step_block(demands, T_NS * 1e-9)
    assert len(out) == 300 and all(s.health == GOOD and s.load_on for s in out)
    assert [s.stamp_ns for s in out] == [i * T_NS for i in range(300)]
    last = out[-1]
    assert last.test_cmd_a == pytest.approx(2.0) and last.load_cmd_a == pytest.approx(5.0)
    st = emu.pack_state()
    assert abs(st['i_load'] / 5.0 - 1) < 0.05
    assert last.v_filt == pytest.approx(st['v_term'], abs=0.06)
    assert last.v_sim == pytest.approx(last.v_filt * 7 / 5)
    # the DAQ's clock: each sample held for one interval, 300 of them (the model runs ahead)
    assert float(emu.control('EMUL:TIME?')) - t_emu0 >= 0.3 - 1e-9
    assert core.session.n_steps >= 300


def test_a_bad_demand_in_a_block_trips_before_the_buffer_reaches_the_load(core, emu):
    core.step_block(next(_blocks(1)), T_NS * 1e-9)
    demands = next(_blocks(1, first_stamp=B * T_NS))
    demands[6] = (demands[6][0], 1e6)        # no sim of this run draws that
    out = core.step_block(demands, T_NS * 1e-9)
    assert core.trip is not None and core.trip.health == UNSPEC_FAILURE
    assert all(not s.load_on or s.health != GOOD for s in out)
    assert emu.load_state()[0] is False      # safe state at once


def test_an_over_temperature_mid_block_trips_on_its_sample(core, emu):
    for demands in _blocks(5):
        assert all(s.health == GOOD for s in core.step_block(demands, T_NS * 1e-9))
    emu.control('EMUL:FAULT:OTEMP 60')       # the LM35 reads 60 C from now
    out = []
    for demands in _blocks(5, first_stamp=50 * T_NS):
        out += core.step_block(demands, T_NS * 1e-9)
    bad = [k for k, s in enumerate(out) if s.health != GOOD]
    # debounced over 3 samples, as per demand: the trip is on a sample, not at a block's end
    assert bad and out[bad[0]].health == OVERHEAT and bad[0] <= 5, [s.health for s in out[:12]]
    assert emu.load_state()[0] is False


def test_block_player_keeps_each_sample_on_its_slot(core):
    """20 blocks submitted every 10 ms: every sample answered, the replies one per sample, in order,
    sent once the block's last slot has come (a buffered read's timing)."""
    import gc
    done = []
    player = BlockPlayer(core.step, T_NS, lambda b, s: done.append((b, s, time.monotonic_ns())),
                         step_block=core.step_block).start()
    gc.collect()
    gc.freeze()   # as the bridge node does at activation: no long collection of the test's objects
    t0 = time.monotonic_ns()
    sent, excused = {}, 0   # excused: samples a late sender made late
    try:
        for k, demands in enumerate(_blocks(20)):
            planned = t0 + k * B * T_NS
            time.sleep(max(0.0, (planned - time.monotonic_ns()) / 1e9))
            block = r.PackCurrentDemandBlock(tuple(r.PackCurrentDemand(st, i) for st, i in demands))
            sent[block.stamp_ns] = now = time.monotonic_ns()
            # sent after its slot (the lead is half a block): the sender's stall, not the player's
            excused += max(0, -(-(now - planned - B * T_NS // 2) // T_NS))
            player.submit(block)
        deadline = time.monotonic() + 5.0
        while len(done) < 20 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        player.stop()
        gc.unfreeze()
    st = player.stats()
    assert len(done) == 20 and st['samples'] == 200, st
    assert [s.stamp_ns for _, ss, _ in done for s in ss] == [i * T_NS for i in range(200)]
    # late samples: a loaded 2-core host can stall the player past a slot; 10x generous. Not where
    # the sender itself stalled (this process, CI: 295 in 3 underruns): the player then runs late
    # for many blocks after it (an 80 ms sender stall made all 14 blocks after it late, 545 samples)
    if excused == 0:
        assert st['late_samples'] <= 20, st
    # a block's reply: at least its lead (half a block) plus its last slot after it was sent
    lat = sorted((t - sent[b.stamp_ns]) / 1e6 for b, _, t in done)
    assert lat[len(lat) // 2] >= 5.0 + 9.0 - 1.0, lat
