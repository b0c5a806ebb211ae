"""Named index layouts of the compiled kernels' arrays (parameters ``P``, float state ``X``, int state
``XI``, output columns).

A :class:`Layout` is one ordered list of names, each a slot or a named block of slots; the indices
follow from the order. The kernel modules turn it into plain module-level ints::

    P_LAYOUT = Layout('P_', 'H', 'TIO', ('RATIO0', 8), 'TRIM')
    export(globals(), P_LAYOUT)   # P_H = 0, P_TIO = 1, P_RATIO0 = 2, P_TRIM = 10, P_SIZE = 11

so the numba code reads ``P[P_TIO]``: numba freezes module-level ints into the compiled code as
constants, exactly as it did with the hand-numbered ones, and a layout edited in the kernel's own
file invalidates numba's on-disk cache of that file. Constant names are ``prefix + NAME.upper()``
(an output column ``'speed_cmd'`` gives ``O_SPEED_CMD``), plus ``prefix + 'SIZE'``.
:meth:`Layout.extend` continues a layout (the HEV state after the slots both kernels share).
"""

from __future__ import annotations


class Layout:
    """Index layout from an ordered list of names; ``(name, width)`` is a block of ``width`` slots
    starting at ``index[name]``."""

    __slots__ = ('prefix', 'fields', 'names', 'index', 'width', 'size')

    def __init__(self, prefix: str, *fields: str | tuple[str, int]):
        self.prefix = prefix
        self.fields = fields
        self.index: dict[str, int] = {}
        self.width: dict[str, int] = {}
        i = 0
        for f in fields:
            name, w = (f, 1) if isinstance(f, str) else f
            if name in self.index or name.upper() == 'SIZE':
                raise ValueError(f'layout {prefix}: duplicate or reserved name {name!r}')
            if not isinstance(w, int) or w < 1:
                raise ValueError(f'layout {prefix}: block {name!r} needs a positive int width')
            self.index[name] = i
            self.width[name] = w
            i += w
        self.names: tuple[str, ...] = tuple(self.index)
        self.size = i

    def extend(self, *fields: str | tuple[str, int]) -> Layout:
        """This layout followed by ``fields`` (same prefix)."""
        return Layout(self.prefix, *self.fields, *fields)

    def constants(self) -> dict[str, int]:
        """``{prefix + NAME: index}`` for every name, and ``prefix + 'SIZE'``."""
        c = {self.prefix + n.upper(): i for n, i in self.index.items()}
        c[self.prefix + 'SIZE'] = self.size
        return c

    def slice(self, name: str) -> slice:
        """The slots of ``name`` (a block, or one slot)."""
        i = self.index[name]
        return slice(i, i + self.width[name])

    def __len__(self) -> int:
        return self.size

    def __repr__(self) -> str:
        return f'Layout({self.prefix!r}, {self.size} slots: {", ".join(self.names)})'


def export(namespace: dict, *layouts: Layout) -> None:
    """Put the constants of ``layouts`` into ``namespace`` (a module's ``globals()``); a name that
    is already there (an import, another layout's constant) is an error, not a silent rebinding."""
    for lay in layouts:
        for name, i in lay.constants().items():
            if name in namespace:
                raise ValueError(f'layout constant {name} is already defined')
            namespace[name] = i


__all__ = ['Layout', 'export']
