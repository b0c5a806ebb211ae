"""setup() for the four ament_python packages: the one source, copied into each package.

Each src/<pkg>/ament_python.py is a byte-for-byte copy of tools/ament_python.py, so that a
package builds alone (its src/ copied into any workspace, colcon plain or --symlink-install, pip);
test/test_layout.py fails when a copy differs (`python tools/ament_python.py` rewrites them).

It reads name, version, description, maintainer and licence from package.xml (the single
source), installs the ament index marker and package.xml, and installs the package's `ros2 run`
shims, the files in src/<pkg>/ros2_run/, into lib/<pkg>/, where `ros2 run` looks.

Why shims: colcon installs console scripts where setup.cfg says, but a non-editable
`pip install` always puts them in bin/. A shim shipped as data_files lands in
<prefix>/lib/<pkg>/<exe> for both, and runs the module with the prefix's own interpreter when
the prefix is a virtual environment, else with python3 from PATH (a colcon/ROS install). The
shims are committed files (SHIM below, one per executable; the layout test checks each one), so a
build writes nothing into the source tree: colcon keeps its build files in its build base.
"""

import os
import sys
import xml.etree.ElementTree as ET

SHIM = """#!/bin/sh
# ros2 run entry point for {pkg}/{exe}: runs `python -m {module}`.
here=$(dirname "$(readlink -f "$0")")
py="$here/../../bin/python3"
[ -x "$py" ] || py=python3
exec "$py" -m {module} "$@"
"""
SHIM_DIR = 'ros2_run'
PACKAGES = ('hail_msgs_py', 'hail_sim', 'hail_hw_bridge', 'hail_supervisor')


def _package_xml(src):
    root = ET.parse(os.path.join(src, 'package.xml')).getroot()
    maintainer = root.find('maintainer')
    return {
        'name': root.findtext('name'),
        'version': root.findtext('version'),
        'description': ' '.join(root.findtext('description').split()),
        'maintainer': maintainer.text.strip(),
        'maintainer_email': maintainer.get('email'),
        'license': root.findtext('license'),
    }


def ament_setup(setup_file, console_scripts=None, install_requires=(), package_data=None):
    """setup_file: the package's setup.py (__file__); console_scripts: {name: 'module:func'} for bin/.

    Paths are relative to the current directory, where setuptools runs: the package's source
    directory, or colcon's build directory, which holds symlinks to the same files
    (--symlink-install); package.xml and the shims are read from the source (realpath).
    """
    from setuptools import find_packages, setup

    src = os.path.dirname(os.path.realpath(setup_file))
    meta = _package_xml(src)
    pkg = meta['name']
    shims = sorted(f for f in os.listdir(os.path.join(src, SHIM_DIR))) if os.path.isdir(
        os.path.join(src, SHIM_DIR)) else []
    data_files = [
        ('share/ament_index/resource_index/packages', [os.path.join('resource', pkg)]),
        (os.path.join('share', pkg), ['package.xml']),
    ]
    if shims:
        data_files.append((os.path.join('lib', pkg), [os.path.join(SHIM_DIR, f) for f in shims]))
    setup(
        **meta,
        packages=find_packages(exclude=['test', 'test.*']),
        package_data=package_data or {},
        include_package_data=False,
        data_files=data_files,
        install_requires=list(install_requires),
        python_requires='>=3.10',
        zip_safe=False,
        entry_points={
            'console_scripts': [f'{k} = {v}' for k, v in sorted((console_scripts or {}).items())]
        },
    )


def _sync(repo):
    """Copy this file into every package (run from tools/: `python tools/ament_python.py`)."""
    with open(os.path.join(repo, 'tools', 'ament_python.py'), encoding='utf-8') as f:
        text = f.read()
    for pkg in PACKAGES:
        path = os.path.join(repo, 'src', pkg, 'ament_python.py')
        with open(path, 'w', encoding='utf-8') as f:
            f.write(text)
        print(path)


if __name__ == '__main__':
    here = os.path.dirname(os.path.realpath(__file__))
    if os.path.basename(here) != 'tools':
        sys.exit('run tools/ament_python.py (the source), not a package copy')
    _sync(os.path.dirname(here))
