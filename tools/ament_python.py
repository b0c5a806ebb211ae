"""Shared setup() for the four ament_python packages.

Each src/<pkg>/setup.py runs this file. It reads name, version, description, maintainer and
licence from package.xml (the single source), installs the ament index marker and package.xml,
and writes one small shell shim per node executable into lib/<pkg>/, where `ros2 run` looks.

Why shims: colcon installs console scripts where setup.cfg says, but a non-editable
`pip install` always puts them in bin/. A shim shipped as data_files lands in
<prefix>/lib/<pkg>/<exe> for both, and runs the module with the prefix's own interpreter when
the prefix is a virtual environment, else with python3 from PATH (a colcon/ROS install).
"""

import os
import stat
import xml.etree.ElementTree as ET

from setuptools import find_packages, setup

SHIM = """#!/bin/sh
# ros2 run entry point for {pkg}/{exe}: runs `python -m {module}`.
here=$(dirname "$(readlink -f "$0")")
py="$here/../../bin/python3"
[ -x "$py" ] || py=python3
exec "$py" -m {module} "$@"
"""


def _package_xml(here):
    root = ET.parse(os.path.join(here, 'package.xml')).getroot()
    maintainer = root.find('maintainer')
    return {
        'name': root.findtext('name'),
        'version': root.findtext('version'),
        'description': ' '.join(root.findtext('description').split()),
        'maintainer': maintainer.text.strip(),
        'maintainer_email': maintainer.get('email'),
        'license': root.findtext('license'),
    }


def _write_shims(here, pkg, executables):
    out_dir = os.path.join('build', 'ros2_run_shims', pkg)
    os.makedirs(os.path.join(here, out_dir), exist_ok=True)
    paths = []
    for exe, module in sorted(executables.items()):
        rel = os.path.join(out_dir, exe)
        path = os.path.join(here, rel)
        with open(path, 'w', encoding='utf-8') as f:
            f.write(SHIM.format(pkg=pkg, exe=exe, module=module))
        os.chmod(path, os.stat(path).st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)
        paths.append(rel)
    return paths


def ament_setup(here, executables, console_scripts=None, install_requires=(), package_data=None):
    """executables: {exe: module} for ros2 run; console_scripts: {name: 'module:func'} for bin/."""
    meta = _package_xml(here)
    pkg = meta['name']
    os.chdir(here)
    data_files = [
        ('share/ament_index/resource_index/packages', [os.path.join('resource', pkg)]),
        (os.path.join('share', pkg), ['package.xml']),
    ]
    if executables:
        data_files.append((os.path.join('lib', pkg), _write_shims(here, pkg, executables)))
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
