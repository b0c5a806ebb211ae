"""hail_sim: the plant side of HAIL; pure simulation runs from here alone.

What it owns: the plant models and their compiled kernels (UUV and HEV, switching and averaged),
the battery model and the cell parameter sets, drive cycles, the trial/vehicle/mission
configuration models (:mod:`.config`; :func:`.config.trial_from_resolved` rebuilds a trial from a
run manifest), the sim loop, `hail-sim` (:mod:`.cli`, :mod:`.sim`), and the sim node
(:mod:`.sim_node`: the shared node; :mod:`.sim_drivers`: one driver per timing mode).

What it may import: :mod:`hail_msgs_py` and third-party libraries; nothing of hail_hw_bridge or
hail_supervisor (test/test_layering.py checks it).
"""
