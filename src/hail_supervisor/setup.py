import os
import runpy

HERE = os.path.dirname(os.path.abspath(__file__))
ament_setup = runpy.run_path(os.path.join(HERE, '..', '..', 'tools', 'ament_python.py'))['ament_setup']

ament_setup(
    HERE,
    executables={'recorder': 'hail_supervisor.recorder_node', 'monitor': 'hail_supervisor.monitor_node',
                 'supervisor': 'hail_supervisor.supervisor_node', 'hail': 'hail_supervisor.cli'},
    console_scripts={'hail': 'hail_supervisor.cli:main'},
    install_requires=['rosbags', 'PyYAML', 'numpy', 'matplotlib', 'rich'],
)
