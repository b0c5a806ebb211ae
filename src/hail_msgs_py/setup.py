import os
import runpy

# The package's own copy of tools/ament_python.py (realpath: colcon --symlink-install runs a
# symlink to this file from its build directory).
ament_setup = runpy.run_path(os.path.join(os.path.dirname(os.path.realpath(__file__)),
                                          'ament_python.py'))['ament_setup']

ament_setup(
    __file__,
    console_scripts={'hail-echo': 'hail_msgs_py.echo:main'},
    install_requires=['PyYAML', 'pydantic', 'numpy'],
    # config/ lives here (the top-level config is a symlink to it), shipped as package data.
    package_data={'hail_msgs_py': ['data/*.xml', 'config/*/*.yaml', 'config/*/*.csv', 'config/*/*.txt',
                                   'config/*/LICENSE*', 'config/*/NOTICE*']},
)
