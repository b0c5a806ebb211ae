import os
import runpy

HERE = os.path.dirname(os.path.abspath(__file__))
ament_setup = runpy.run_path(os.path.join(HERE, '..', '..', 'tools', 'ament_python.py'))['ament_setup']

ament_setup(
    HERE,
    executables={'hail-bench': 'hail_hw_bridge.emulator', 'bridge': 'hail_hw_bridge.bridge_node'},
    console_scripts={'hail-bench': 'hail_hw_bridge.emulator:main',
                     'hail-bridge': 'hail_hw_bridge.bridge_node:main'},
    install_requires=[],
)
