import os
import runpy

HERE = os.path.dirname(os.path.abspath(__file__))
ament_setup = runpy.run_path(os.path.join(HERE, '..', '..', 'tools', 'ament_python.py'))['ament_setup']

ament_setup(
    HERE,
    executables={'hail-sim': 'hail_sim.cli', 'sim_node': 'hail_sim.sim_node'},
    console_scripts={'hail-sim': 'hail_sim.cli:main'},
    install_requires=['numpy', 'numba', 'PyYAML', 'pydantic', 'tqdm', 'matplotlib'],
)
