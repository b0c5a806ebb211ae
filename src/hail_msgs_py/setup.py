import os
import runpy

HERE = os.path.dirname(os.path.abspath(__file__))
ament_setup = runpy.run_path(os.path.join(HERE, '..', '..', 'tools', 'ament_python.py'))['ament_setup']

ament_setup(
    HERE,
    executables={'echo': 'hail_msgs_py.echo'},
    console_scripts={'hail-echo': 'hail_msgs_py.echo:main'},
    install_requires=['PyYAML'],
    package_data={'hail_msgs_py': ['data/*.xml']},
)
