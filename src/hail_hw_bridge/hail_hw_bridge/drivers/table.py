"""Building blocks of the declarative dialect tables, and the named registry they live in.

A dialect table entry (:class:`~.scpi_load.LoadDialect`, :class:`~.scpi_supply.SupplyDialect`)
is made of these: each names the exact text the driver sends and, for the bench emulator, the
SCPI header its persona answers (``node``: long form in mixed case, ``[optional]`` nodes, ``#``
for a numeric suffix, as in :mod:`hail_hw_bridge.emulator.scpi_parser`). Without a ``node`` the
persona answers the header exactly as the driver writes it. The driver and the emulator's
persona are both derived from the same entry, so a new dialect is one entry.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Generic, TypeVar

T = TypeVar('T')


def _header(text: str) -> str:
    """``':SOUR:CURR:LEV:IMM {a}'`` -> ``':SOUR:CURR:LEV:IMM'``; ``'MODE?'`` -> ``'MODE'``."""
    return text.split(None, 1)[0].rstrip('?')


@dataclass(frozen=True)
class Cmd:
    """One command: ``send`` as the driver writes it (``{channel}``, ``{mode}`` placeholders)."""

    send: str
    node: str = ''

    @property
    def spec(self) -> str:
        """The header the emulator's persona registers for it."""
        return self.node or _header(self.send)


@dataclass(frozen=True)
class Setting:
    """A value node: ``set`` with ``{a}`` (amps) or ``{v}`` (volts), its ``query`` (None: not
    readable), and ``hi``: the largest value the emulated instrument accepts (None: the
    persona's default for that role)."""

    set: str
    query: str | None = None
    node: str = ''
    hi: float | None = None

    @property
    def spec(self) -> str:
        return self.node or _header(self.set)


@dataclass(frozen=True)
class Switch:
    """An on/off node (input, output, external programming) and its state query."""

    on: str
    off: str
    query: str
    node: str = ''

    @property
    def spec(self) -> str:
        return self.node or _header(self.on)


def setup_command(dialect, role: str) -> str:
    """A dialect's ``setup`` role as sent: ``'cls'`` is ``*CLS``, any other names a
    :class:`Cmd` or :class:`Setting` field of the dialect (``remote``, ``select``)."""
    if role == 'cls':
        return '*CLS'
    entry = getattr(dialect, role, None)
    text = entry.send if isinstance(entry, Cmd) else entry.set if isinstance(entry, Setting) else ''
    if not text:
        raise ValueError(f'dialect {dialect.key!r}: setup role {role!r} has no command')
    return text


class Registry(Mapping[str, T], Generic[T]):
    """Named entries (drivers, dialects); a lookup of an unknown name lists the valid ones."""

    def __init__(self, what: str, entries: Mapping[str, T] | None = None):
        self.what = what
        self._entries: dict[str, T] = dict(entries or {})

    def register(self, name: str, entry: T) -> T:
        if name in self._entries:
            raise ValueError(f'{self.what} {name!r} is already registered')
        self._entries[name] = entry
        return entry

    def _unknown(self, name: object) -> str:
        return f'unknown {self.what} {name!r}; valid: {", ".join(self._entries)}'

    def check(self, name: str) -> str:
        """``name`` if registered, else a ValueError naming it and the valid names."""
        if name not in self._entries:
            raise ValueError(self._unknown(name))
        return name

    def __getitem__(self, name: str) -> T:
        try:
            return self._entries[name]
        except KeyError:
            raise KeyError(self._unknown(name)) from None

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def __repr__(self) -> str:
        return f'Registry({self.what!r}: {", ".join(self._entries)})'
