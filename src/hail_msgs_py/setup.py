import os
import runpy

HERE = os.path.dirname(os.path.abspath(__file__))
ament_setup = runpy.run_path(os.path.join(HERE, '..', '..', 'tools', 'ament_python.py'))['ament_setup']

ament_setup(
    HERE,
    executables={'echo': 'hail_msgs_py.echo'},
    console_scripts={'hail-echo': 'hail_msgs_py.echo:main'},
    install_requires=['PyYAML', 'pydantic', 'numpy'],
    # config/ is the repository's top-level config tree (a symlink here), shipped as package data.
    package_data={'hail_msgs_py': ['data/*.xml', 'config/*/*.yaml', 'config/*/*.csv', 'config/*/*.txt',
                                   'config/*/LICENSE*', 'config/*/NOTICE*']},
)
