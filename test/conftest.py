"""Session set-up for every test: an isolated, loopback-only ROS environment.

- ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST is forced (a user's remote opt-in never leaks into tests),
  the shipped Fast DDS profile is used, ROS_LOG_DIR is a temp dir, and ROS_DOMAIN_ID is one that no
  other HAIL run on this machine holds (an flock'ed lease).
- The loopback guard (a separate capture process, root only) counts RTPS packets leaving any
  non-loopback interface during the whole session; any such packet fails the run.
- `node_process` starts child processes and always stops them by PID.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from harness import NodeProcess, fastdds_shm_clean  # noqa: E402

_STATE: dict = {}


def pytest_configure(config):
    from hail_msgs_py.env import DomainLease, fastdds_profile_path
    lease = DomainLease(prefer=(os.getpid() % 100) + 1)
    _STATE['lease'] = lease
    log_dir = tempfile.mkdtemp(prefix='hail-test-roslog-')
    os.environ.update({
        'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
        'FASTRTPS_DEFAULT_PROFILES_FILE': str(fastdds_profile_path()),
        'ROS_DOMAIN_ID': str(lease.domain_id),
        'ROS_LOG_DIR': log_dir,
        'PYTHONUNBUFFERED': '1',
        'MPLBACKEND': 'Agg',
    })
    os.environ.pop('ROS_STATIC_PEERS', None)
    os.environ.pop('ROS_LOCALHOST_ONLY', None)


def pytest_report_header(config):
    return (f"ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID')} "
            f"ROS_AUTOMATIC_DISCOVERY_RANGE={os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE')} "
            f"ROS_LOG_DIR={os.environ.get('ROS_LOG_DIR')}")


@pytest.fixture(scope='session', autouse=True)
def loopback_guard(tmp_path_factory):
    """Fails the session if any RTPS packet left through a non-loopback interface."""
    report = tmp_path_factory.mktemp('loopback-guard') / 'report.json'
    proc = NodeProcess([sys.executable, str(Path(__file__).parent / 'loopback_guard.py'), str(report)],
                       dict(os.environ), name='loopback_guard').start()
    m = proc.wait_for_output(r'^(ready|unavailable.*)$', timeout=30)
    if m.group(1) != 'ready':
        warnings.warn(f'loopback guard not running ({m.group(1)}): DDS traffic is not being checked',
                      stacklevel=1)
        proc.stop()
        yield None
        return
    _STATE['guard_report'] = report
    yield report
    proc.stop()
    result = json.loads(report.read_text())
    _STATE['guard_result'] = result
    assert not result['outgoing_rtps'], (
        f'DDS (RTPS) packets left loopback during the tests: {result["outgoing_rtps"]}')


def pytest_terminal_summary(terminalreporter):
    result = _STATE.get('guard_result')
    if result is not None:
        terminalreporter.write_line(
            f"loopback guard: {result['loopback_rtps']} RTPS packets on lo, "
            f"{sum(result['outgoing_rtps'].values())} leaving other interfaces")
    out = fastdds_shm_clean()
    zombies = [ln for ln in out.splitlines() if 'zombie' in ln and not ln.startswith('0 ')]
    if zombies:
        terminalreporter.write_line('fastdds shm clean after the session: ' + '; '.join(zombies))


def pytest_unconfigure(config):
    lease = _STATE.pop('lease', None)
    if lease:
        lease.release()


@pytest.fixture
def ros_env() -> dict[str, str]:
    """Environment for child processes: this session's isolated ROS settings."""
    return dict(os.environ)


@pytest.fixture
def node_process(ros_env):
    """Factory: node_process(args, name=None, env=None) -> started NodeProcess, stopped at teardown."""
    started: list[NodeProcess] = []

    def start(args, name=None, env=None, cwd=None) -> NodeProcess:
        p = NodeProcess(args, env if env is not None else ros_env, name=name, cwd=cwd).start()
        started.append(p)
        return p

    yield start
    for p in reversed(started):
        p.stop()


@pytest.fixture
def rclpy_node(request):
    """An in-process rclpy node in its own context (shut down at teardown), in the default trial
    namespace (/hail): the contract's relative names resolve as in the nodes under test."""
    import rclpy
    from hail_msgs_py import contract
    from hail_msgs_py.env import apply_ros_defaults
    apply_ros_defaults()
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node(f'test_{request.node.name[:40]}'.replace('[', '_').replace(']', '_')
                             .replace('-', '_').replace('.', '_'), context=ctx,
                             namespace=contract.DEFAULT_NAMESPACE)
    yield node
    node.destroy_node()
    ctx.try_shutdown()


def run_quiet(args, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(args, capture_output=True, text=True, **kw)
