"""Small instrument interfaces the bridge core talks to (no transport details leak through)."""

from __future__ import annotations

import abc
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Measurement:
    """One readback from the test pack side. NaN where the instrument does not measure it."""

    voltage_v: float
    current_a: float = float('nan')


@dataclass(frozen=True)
class LoadLimits:
    """Limits written into a DC load at configure time and read back.

    ``None`` means "do not set" (the dialect has no such command, or the bench does not want it).
    """

    current_range_a: float | None = 6.0
    current_protection_a: float | None = None
    undervoltage_v: float | None = 15.0     # Von / minimum voltage cutoff (3 V per cell)
    overvoltage_v: float | None = None


@dataclass(frozen=True)
class SupplyLimits:
    voltage_v: float = 21.0
    current_a: float = 3.0
    ovp_v: float | None = 21.5


@dataclass
class LimitReadback:
    """What the instrument reported after the limits were written (None where not readable)."""

    values: dict[str, float] = field(default_factory=dict)


class DCLoad(abc.ABC):
    """A DC electronic load in constant-current mode."""

    name = 'load'

    @abc.abstractmethod
    def identify(self) -> str: ...

    @abc.abstractmethod
    def configure(self, limits: LoadLimits) -> LimitReadback:
        """Remote mode, CC mode, range and in-instrument limits; reads each back."""

    @abc.abstractmethod
    def set_current(self, current_a: float) -> None: ...

    @abc.abstractmethod
    def set_input(self, on: bool) -> None: ...

    @abc.abstractmethod
    def input_state(self) -> bool: ...

    @abc.abstractmethod
    def measure(self) -> Measurement: ...

    def set_and_measure(self, current_a: float) -> Measurement:
        """Set the current and read the pack back, in one round trip where the instrument can."""
        self.set_current(current_a)
        return self.measure()

    @abc.abstractmethod
    def drain_errors(self) -> list[tuple[int, str]]: ...

    @abc.abstractmethod
    def safe_state(self) -> list[str]:
        """Current 0, input off. Never raises; returns the problems met on the way (if any)."""

    @abc.abstractmethod
    def close(self) -> None: ...


class DCSupply(abc.ABC):
    name = 'supply'

    @abc.abstractmethod
    def identify(self) -> str: ...

    @abc.abstractmethod
    def configure(self, limits: SupplyLimits) -> LimitReadback: ...

    @abc.abstractmethod
    def set_output(self, on: bool) -> None: ...

    @abc.abstractmethod
    def output_state(self) -> bool: ...

    @abc.abstractmethod
    def measure(self) -> Measurement: ...

    @abc.abstractmethod
    def drain_errors(self) -> list[tuple[int, str]]: ...

    @abc.abstractmethod
    def safe_state(self) -> list[str]: ...

    @abc.abstractmethod
    def close(self) -> None: ...


class AnalogIO(abc.ABC):
    """Analog outputs and inputs of a DAQ board (volts)."""

    @abc.abstractmethod
    def write_ao(self, channel: int, volts: float) -> None: ...

    @abc.abstractmethod
    def read_ai(self, channels: tuple[int, ...]) -> tuple[float, ...]: ...

    def write_and_read(self, channel: int, volts: float,
                       ai_channels: tuple[int, ...]) -> tuple[float, ...]:
        """Write one output and sample inputs; one round trip where the board allows."""
        self.write_ao(channel, volts)
        return self.read_ai(ai_channels)

    def safe_state(self) -> list[str]:
        return []

    def close(self) -> None:  # noqa: B027 - optional hook, nothing to release by default
        return None


class TemperatureSensor(abc.ABC):
    @abc.abstractmethod
    def read_c(self) -> float: ...
