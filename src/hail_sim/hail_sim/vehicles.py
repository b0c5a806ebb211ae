"""The vehicle kinds: one registry from a vehicle config's ``kind`` to its plant class, and the one
factory that builds a trial's plant.

    from hail_sim.vehicles import make_plant
    plant = make_plant(load_trial('hev_udds'), 'averaged')   # a HevPlant; fidelity None: the trial's

Adding a vehicle kind: its config classes (registered in :data:`hail_sim.config.VEHICLE_KINDS` and
:data:`~hail_sim.config.MISSION_KINDS`), a kernel module (layouts from :mod:`hail_sim.layout`, the
common slots and helpers of :mod:`hail_sim.kernel_common`), a :class:`~hail_sim.plant_base.PlantBase`
subclass, and its entry here.
"""

from __future__ import annotations

from .config import ResolvedTrial
from .hev_plant import HevPlant
from .plant import Plant
from .plant_base import PlantBase

PLANTS: dict[str, type[PlantBase]] = {cls.kind: cls for cls in (Plant, HevPlant)}


def plant_class(kind: str) -> type[PlantBase]:
    """The plant class of vehicle ``kind`` (a vehicle config's ``kind``)."""
    try:
        return PLANTS[kind]
    except KeyError:
        raise ValueError(f'no plant for vehicle kind {kind!r} (known: {", ".join(PLANTS)})') from None


def make_plant(rt: ResolvedTrial, fidelity: str | None = None, buffer_periods: int = 1024) -> PlantBase:
    """The plant of the trial's vehicle kind at ``fidelity`` (None: the trial's ``sim.fidelity``)."""
    return plant_class(rt.vehicle.kind)(rt, fidelity, buffer_periods)


__all__ = ['PLANTS', 'plant_class', 'make_plant']
