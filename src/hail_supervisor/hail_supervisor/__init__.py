"""hail_supervisor: the top floor of HAIL, running trials around the sim and the bridge.

What it owns: resolving a run into its manifest (:mod:`.resolve`), the limit checks and the
shutdown sequence (:mod:`.limits`, :mod:`.supervisor_node`), the recorder and bags
(:mod:`.recorder_node`, :mod:`.bag`), the trial runner (:mod:`.trial`, :mod:`.processes`), the
report (:mod:`.report`), the monitor and operator commands (:mod:`.monitor`, :mod:`.monitor_node`)
and the `hail` command (:mod:`.cli`).

What it may import: every other HAIL package, and third-party libraries. Its nodes take their run
from the manifest; only :mod:`.resolve` reads a trial's and a bench's files.
"""
