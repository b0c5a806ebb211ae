"""`ros2 run` layout: each package installs lib/<pkg>/<exe> with the ament index entries.

Checked twice, both as ros2run resolves executables (ament_index_python.get_package_prefix, then
the executable files in <prefix>/lib/<pkg>), each run with --help:
- a non-editable `pip install` into a fresh virtual environment (AMENT_PREFIX_PATH=$VIRTUAL_ENV);
- `colcon build` (isolated install), with the environment from install/setup.bash.
"""

import os
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ['hail_msgs_py', 'hail_sim', 'hail_hw_bridge', 'hail_supervisor']

# Mirrors ros2run.api.get_executable_path: files in <prefix>/lib/<pkg> with the executable bit.
RESOLVE = r'''
import json, os, sys
from ament_index_python.packages import get_package_prefix, get_package_share_directory
out = {}
for pkg in sys.argv[1:]:
    prefix = get_package_prefix(pkg)
    lib = os.path.join(prefix, 'lib', pkg)
    exes = sorted(f for f in os.listdir(lib) if os.access(os.path.join(lib, f), os.X_OK)
                  and os.path.isfile(os.path.join(lib, f))) if os.path.isdir(lib) else []
    out[pkg] = {'prefix': prefix, 'lib': lib, 'exes': exes,
                'package_xml': os.path.isfile(os.path.join(get_package_share_directory(pkg), 'package.xml'))}
print(json.dumps(out))
'''


def _resolve(python, env):
    import json
    res = subprocess.run([python, '-c', RESOLVE, *PACKAGES], env=env, capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout)


def _run_help(exe_path, env):
    res = subprocess.run([exe_path, '--help'], env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, f'{exe_path} --help failed ({res.returncode}):\n{res.stdout}\n{res.stderr}'
    assert 'usage' in res.stdout.lower(), f'{exe_path} --help printed no usage:\n{res.stdout}'
    return res.stdout


def _check_layout(found, expect_prefix, env):
    for pkg in PACKAGES:
        info = found[pkg]
        assert Path(info['prefix']).resolve() == Path(expect_prefix(pkg)).resolve(), pkg
        assert info['package_xml'], f'{pkg}: share/{pkg}/package.xml missing'
        assert info['exes'], f'{pkg}: no executable in {info["lib"]} (ros2 run would find nothing)'
        for exe in info['exes']:
            _run_help(os.path.join(info['lib'], exe), env)


@pytest.fixture(scope='module')
def pip_prefix(tmp_path_factory):
    """A fresh venv with the four packages installed non-editably; deps come from the dev venv."""
    prefix = tmp_path_factory.mktemp('ros2run') / 'venv'
    venv.EnvBuilder(with_pip=False, symlinks=True).create(prefix)
    site = Path(sysconfig.get_path('purelib'))
    new_site = prefix / 'lib' / f'python{sys.version_info.major}.{sys.version_info.minor}' / 'site-packages'
    # Dependencies (rclpy, numpy, ...) from the dev venv, processed as a site dir so the ROS wheels'
    # bootstrap .pth runs; the editable finders it also carries sort after the real install.
    (new_site / 'zz_hail_dev_deps.pth').write_text(f'import site; site.addsitedir({str(site)!r})\n')
    res = subprocess.run(
        [sys.executable, '-m', 'pip', 'install', '--quiet', '--no-deps', '--no-build-isolation',
         '--ignore-installed',  # never uninstall the dev venv's editable copies
         '--prefix', str(prefix), *[str(REPO / 'src' / p) for p in PACKAGES]],
        capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    return prefix


def test_pip_install_gives_ros2_run_layout(pip_prefix, ros_env):
    env = dict(ros_env, AMENT_PREFIX_PATH=str(pip_prefix), VIRTUAL_ENV=str(pip_prefix))
    py = str(pip_prefix / 'bin' / 'python3')
    found = _resolve(py, env)
    _check_layout(found, lambda pkg: pip_prefix, env)
    # the executables run the installed copy, not the source tree
    res = subprocess.run([py, '-c', 'import hail_sim, hail_msgs_py; print(hail_sim.__file__)'],
                         env=env, capture_output=True, text=True, timeout=60)
    assert str(pip_prefix) in res.stdout, res.stdout + res.stderr


def test_config_ships_as_package_data(pip_prefix, ros_env):
    env = dict(ros_env, VIRTUAL_ENV=str(pip_prefix))
    code = ('from importlib import resources; import hail_sim, hail_msgs_py; '
            'root = resources.files("hail_msgs_py") / "config"; '
            'print(sorted(p.name for p in root.iterdir())); '
            'print(sum(1 for d in root.iterdir() if d.is_dir()'
            ' for f in d.iterdir() if f.name.endswith(".yaml"))); '
            'print((resources.files("hail_msgs_py") / "data" / "fastdds_profile.xml").is_file())')
    res = subprocess.run([str(pip_prefix / 'bin' / 'python3'), '-c', code], env=env,
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    dirs, n_yaml, profile = res.stdout.split('\n')[:3]
    for d in ('vehicles', 'packs', 'missions', 'benches', 'trials'):
        assert d in dirs
    assert int(n_yaml) == len(list((REPO / 'config').glob('*/*.yaml')))
    assert profile == 'True'


def test_colcon_build_gives_ros2_run_layout(tmp_path, ros_env):
    colcon = Path(sys.executable).parent / 'colcon'
    res = subprocess.run(
        [str(colcon), '--log-base', str(tmp_path / 'log'), 'build', '--base-paths', str(REPO / 'src'),
         '--build-base', str(tmp_path / 'build'), '--install-base', str(tmp_path / 'install')],
        cwd=tmp_path, env=ros_env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    # The environment a user gets from `source install/setup.bash`, on a machine whose python3 is
    # the one with ROS (here: the dev venv's, first on PATH).
    base = dict(ros_env, PATH=f'{Path(sys.executable).parent}:{ros_env.get("PATH", "")}')
    dump = subprocess.run(['bash', '-c', f'source {tmp_path}/install/setup.bash && env -0'],
                          env=base, capture_output=True, timeout=60)
    assert dump.returncode == 0, dump.stderr
    env = dict(kv.split('=', 1) for kv in dump.stdout.decode().split('\0') if '=' in kv)
    found = _resolve(sys.executable, env)
    _check_layout(found, lambda pkg: tmp_path / 'install' / pkg, env)
