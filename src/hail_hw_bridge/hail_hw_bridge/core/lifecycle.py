"""The bridge's lifecycle state: one enum, owned by :class:`~.bridge_core.BridgeCore`.

The values are the strings the node prints and the diagnostics show (``StrEnum``).
"""

from __future__ import annotations

from enum import StrEnum


class BridgeState(StrEnum):
    UNCONFIGURED = 'unconfigured'   # no instruments configured (or configure failed)
    INACTIVE = 'inactive'           # configured, instruments in the safe state
    ACTIVE = 'active'               # load input (and supply output) on, answering demands
    TRIPPED = 'tripped'             # a trip drove the instruments to the safe state (latched)
    FINALIZED = 'finalized'         # shut down, instruments closed


S = BridgeState
# every transition the core makes; anything else is a bug and raises
TRANSITIONS: dict[BridgeState, frozenset[BridgeState]] = {
    S.UNCONFIGURED: frozenset({S.UNCONFIGURED, S.INACTIVE, S.FINALIZED}),
    S.INACTIVE: frozenset({S.UNCONFIGURED, S.INACTIVE, S.ACTIVE, S.FINALIZED}),
    S.ACTIVE: frozenset({S.UNCONFIGURED, S.INACTIVE, S.TRIPPED, S.FINALIZED}),
    S.TRIPPED: frozenset({S.UNCONFIGURED, S.INACTIVE, S.TRIPPED, S.FINALIZED}),
    S.FINALIZED: frozenset({S.FINALIZED}),
}
del S
