import os
import runpy

HERE = os.path.dirname(os.path.abspath(__file__))
ament_setup = runpy.run_path(os.path.join(HERE, '..', '..', 'tools', 'ament_python.py'))['ament_setup']

ament_setup(
    HERE,
    executables={'hail-sim': 'hail_sim.cli', 'sim_node': 'hail_sim.sim_node'},
    console_scripts={'hail-sim': 'hail_sim.cli:main'},
    install_requires=['numpy', 'numba', 'PyYAML', 'pydantic', 'tqdm', 'matplotlib'],
    # config/ is the repository's top-level config tree (a symlink here), shipped as package data.
    package_data={'hail_sim': ['config/*/*.yaml', 'config/*/*.csv', 'config/*/*.txt',
                               'config/*/LICENSE*', 'config/*/NOTICE*']},
)
