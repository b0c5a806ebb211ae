"""hail_hw_bridge: the hardware side of HAIL, between the sim's pack and the real test pack.

What it owns:

- ``drivers/``: the instrument drivers behind the small interfaces of :mod:`.interfaces`
  (:class:`~.interfaces.DCLoad`, :class:`~.interfaces.DCSupply`, :class:`~.interfaces.AnalogIO`,
  :class:`~.interfaces.TemperatureSensor`, :class:`~.interfaces.IndependentLogger`,
  :class:`~.interfaces.EmulatorControl`), and the named registries they are chosen from
  (:mod:`.drivers.registry`: load drivers; one declarative dialect table per SCPI family,
  :data:`~.drivers.scpi_load.LOAD_DIALECTS` and :data:`~.drivers.scpi_supply.SUPPLY_DIALECTS`).
  Transports (VISA, serial, scripted) are :mod:`.transport`.
- ``core/``: plain Python, no rclpy. :class:`~.core.bridge_core.BridgeCore` composes the safety
  chain (:mod:`.core.safety`: what decides safe or trip) and the instrument session
  (:mod:`.core.session`: the instruments' I/O) and owns the lifecycle state
  (:class:`~.core.lifecycle.BridgeState`); :mod:`.core.build` builds a bench file's instruments
  from the registries.
- :mod:`.bridge_node`: the ROS 2 lifecycle node, a thin adapter over BridgeCore (with
  :mod:`.ros_pump` and :mod:`.cdr` for the 1 kHz demand path).
- :mod:`.config`: the bench file (``config/benches/*.yaml``).
- ``emulator/``: the bench emulator, a separate process speaking each instrument's protocol
  (tests and CI); its SCPI load and supply personas are derived from the drivers' dialect tables.

What it may import: :mod:`hail_msgs_py` (contract, records, configio, units, snapshot format),
rclpy and the ROS message packages in the node only, and third-party libraries. The emulator may
also use hail_sim's battery model (:mod:`hail_sim.battery`); nothing else of hail_sim, and
nothing of hail_supervisor. The node takes its run (packs, I/O period, bench) from the run
manifest (:mod:`hail_msgs_py.manifest`), never from the trial's files. test/test_layering.py
checks these rules.
"""
