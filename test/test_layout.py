"""`ros2 run` layout: each package installs lib/<pkg>/<exe> with the ament index entries.

Checked as ros2run resolves executables (ament_index_python.get_package_prefix, then the
executable files in <prefix>/lib/<pkg>), each run with --help:
- a non-editable `pip install` into a fresh virtual environment (AMENT_PREFIX_PATH=$VIRTUAL_ENV);
- `colcon build` (isolated install), plain and --symlink-install, in a copy of the repository used
  as the workspace (its colcon.meta read) and with src/ alone copied into an empty workspace, with
  the environment from install/setup.bash; the source tree holds no build output afterwards.
Each package builds alone: its setup.py uses its own copy of tools/ament_python.py (checked here)
and its committed ros2_run/ shims (checked against the helper's template).
"""

import filecmp
import os
import re
import runpy
import shutil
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


def test_each_package_has_its_own_copy_of_the_setup_helper():
    for pkg in PACKAGES:
        copy = REPO / 'src' / pkg / 'ament_python.py'
        assert copy.is_file() and filecmp.cmp(copy, REPO / 'tools' / 'ament_python.py', shallow=False), (
            f'{copy} differs from tools/ament_python.py: run `python tools/ament_python.py`')


def test_ros2_run_shims_follow_the_template():
    helper = runpy.run_path(str(REPO / 'tools' / 'ament_python.py'))
    assert tuple(helper['PACKAGES']) == tuple(PACKAGES)
    for pkg in PACKAGES:
        shims = sorted((REPO / 'src' / pkg / helper['SHIM_DIR']).iterdir())
        assert shims, f'{pkg}: no ros2_run shim'
        for shim in shims:
            module = re.search(r'-m (\S+) "\$@"', shim.read_text()).group(1)
            assert shim.read_text() == helper['SHIM'].format(pkg=pkg, exe=shim.name, module=module), shim
            assert os.access(shim, os.X_OK), f'{shim} is not executable (git: mode 100755)'
            mod = REPO / 'src' / pkg / Path(*module.split('.'))
            assert mod.with_suffix('.py').is_file() or (mod / '__main__.py').is_file(), (shim, module)


# what a source copy leaves out: a checkout's git data, venv and earlier outputs
_NOT_SOURCE = shutil.ignore_patterns('.git', '.venv', 'out', 'build', 'install', 'log', '__pycache__',
                                     '*.egg-info', '.pytest_cache', '.ruff_cache')


def _build_output_in(tree: Path) -> list[str]:
    return sorted(str(p.relative_to(tree)) for p in tree.rglob('*')
                  if p.is_dir() and (p.name == 'build' or p.name.endswith('.egg-info')))


@pytest.mark.parametrize('symlink', [False, True], ids=['plain', 'symlink-install'])
@pytest.mark.parametrize('workspace', ['repo', 'src-alone'])
def test_colcon_build_gives_ros2_run_layout(tmp_path, ros_env, workspace, symlink):
    """`colcon build` in the repository (a copy: the workspace is its root, colcon.meta read) or
    in an empty workspace holding a copy of src/ alone; plain and --symlink-install."""
    ws = tmp_path / 'ws'
    if workspace == 'repo':
        shutil.copytree(REPO, ws, symlinks=True, ignore=_NOT_SOURCE)
    else:
        shutil.copytree(REPO / 'src', ws / 'src', symlinks=True, ignore=_NOT_SOURCE)
    colcon = Path(sys.executable).parent / 'colcon'
    res = subprocess.run([str(colcon), 'build', *(['--symlink-install'] if symlink else [])],
                         cwd=ws, env=ros_env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert _build_output_in(ws / 'src') == [], 'the build wrote into the source tree'
    if workspace == 'repo':
        log = (ws / 'log' / 'latest_build' / 'logger_all.log').read_text()
        assert f"Using configuration from '{ws / 'colcon.meta'}'" in log, 'colcon.meta not read'
    # The environment a user gets from `source install/setup.bash`, on a machine whose python3 is
    # the one with ROS (here: the dev venv's, first on PATH).
    base = dict(ros_env, PATH=f'{Path(sys.executable).parent}:{ros_env.get("PATH", "")}')
    dump = subprocess.run(['bash', '-c', f'source {ws}/install/setup.bash && env -0'],
                          env=base, capture_output=True, timeout=60)
    assert dump.returncode == 0, dump.stderr
    env = dict(kv.split('=', 1) for kv in dump.stdout.decode().split('\0') if '=' in kv)
    found = _resolve(sys.executable, env)
    _check_layout(found, lambda pkg: ws / 'install' / pkg, env)
    # the installed (or, --symlink-install, the build space's) modules run, not the source tree's
    code = 'import hail_sim, hail_supervisor; print(hail_sim.__file__); print(hail_supervisor.__file__)'
    res = subprocess.run(['python3', '-c', code], env=env, capture_output=True, text=True, timeout=60)
    where = ws / ('build' if symlink else 'install')
    assert res.returncode == 0 and all(line.startswith(str(where)) for line in res.stdout.split()), (
        res.stdout + res.stderr)
    if symlink:  # a source edit is live: the build space links to the source
        assert Path(res.stdout.split()[0]).resolve() == (ws / 'src' / 'hail_sim' / 'hail_sim'
                                                         / '__init__.py').resolve()
