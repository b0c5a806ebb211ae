"""The trial's `limits` section: the supervisor's limits and what each does when it fires.

Part of the contract (no rclpy): the sim's config validation registers it as the trial section
`limits`, so `hail-sim validate` and `hail trial` refuse a bad one before anything starts, and the
supervisor (hail_supervisor.limits) applies it from the run manifest.
"""

from __future__ import annotations

import enum

from pydantic import BaseModel, ConfigDict, Field, model_validator

from .units import Q


class Action(str, enum.Enum):
    WARN = 'warn'  # an event, nothing else
    END_TRIAL = 'end_trial'  # the normal end: the shutdown sequence, trial complete
    SAFE_STOP = 'safe_stop'  # a fault: the shutdown sequence, trial failed
    RESTART = 'restart'  # a lost sim: restart it from the latest snapshot (the trial runner does)


class ActionsConfig(BaseModel):
    model_config = ConfigDict(extra='forbid', frozen=True)
    soc: Action = Action.END_TRIAL
    cell_voltage: Action = Action.SAFE_STOP
    temperature: Action = Action.SAFE_STOP
    bridge_trip: Action = Action.SAFE_STOP
    stale: Action = Action.WARN
    lost_sim: Action = Action.RESTART
    lost_bridge: Action = Action.SAFE_STOP


class LimitsConfig(BaseModel):
    """The trial's `limits` section (every key optional; defaults are the seed's)."""

    model_config = ConfigDict(extra='forbid', frozen=True)
    soc_start: float = Field(0.85, gt=0.0, le=1.0)
    soc_start_tolerance: float = Field(0.02, ge=0.0, le=1.0)
    soc_stop: float = Field(0.20, ge=0.0, lt=1.0)
    cell_voltage_min: Q('V') = Field(3.0, gt=0.0)
    cell_voltage_max: Q('V') = Field(4.2, gt=0.0)
    temperature_warn: Q('degC') = 40.0
    temperature_max: Q('degC') = 45.0
    debounce_samples: int = Field(3, ge=1, le=1000)
    stale_after: Q('s') = Field(2.0, gt=0.0)
    lost_after: Q('s') = Field(5.0, gt=0.0)
    actions: ActionsConfig = ActionsConfig()

    @model_validator(mode='after')
    def _order(self):
        if self.cell_voltage_min >= self.cell_voltage_max:
            raise ValueError('cell_voltage_min must be below cell_voltage_max')
        if self.temperature_warn > self.temperature_max:
            raise ValueError('temperature_warn must not exceed temperature_max')
        if self.stale_after >= self.lost_after:
            raise ValueError('stale_after must be shorter than lost_after')
        if self.soc_stop >= self.soc_start:
            raise ValueError('soc_stop must be below soc_start')
        return self


