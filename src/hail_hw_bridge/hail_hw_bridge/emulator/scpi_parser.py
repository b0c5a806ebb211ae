"""A small SCPI command parser for the bench emulator.

Supports short and long mnemonics (``MEAS:VOLT?`` = ``MEASure:VOLTage?``, any case), optional
nodes (``[:SOURce]:CURRent[:LEVel][:IMMediate]``), numeric node suffixes (``SOUR1``, ``CH2``),
``;``-compounded program messages with the SCPI path rule (a header after ``;`` is relative to
the previous command's node unless it starts with ``:`` or ``*``; if it does not resolve there,
it is tried from the root, as most instruments do), and an IEEE 488.2 / SCPI error queue
(``SYST:ERR?`` -> ``-113,"Undefined header"``; ``0,"No error"`` when empty; -350 on overflow).

Command errors (-1xx) discard the rest of the message; execution errors (-2xx) do not.
"""

from __future__ import annotations

import re
from collections import deque
from dataclasses import dataclass, field
from typing import Callable

ERROR_TEXT = {
    0: 'No error',
    -100: 'Command error',
    -101: 'Invalid character',
    -102: 'Syntax error',
    -104: 'Data type error',
    -108: 'Parameter not allowed',
    -109: 'Missing parameter',
    -113: 'Undefined header',
    -200: 'Execution error',
    -221: 'Settings conflict',
    -222: 'Data out of range',
    -224: 'Illegal parameter value',
    -300: 'Device-specific error',
    -350: 'Queue overflow',
    -400: 'Query error',
}


class ScpiError(Exception):
    def __init__(self, code: int, detail: str = ''):
        super().__init__(code, detail)
        self.code = code
        self.detail = detail

    def text(self) -> str:
        base = ERROR_TEXT.get(self.code, 'Error')
        return f'{base};{self.detail}' if self.detail else base


class ErrorQueue:
    def __init__(self, size: int = 20):
        self.size = size
        self.q: deque[tuple[int, str]] = deque()

    def push(self, code: int, text: str) -> None:
        if len(self.q) >= self.size:
            self.q[-1] = (-350, ERROR_TEXT[-350])
            return
        self.q.append((code, text))

    def pop(self) -> str:
        if not self.q:
            return '0,"No error"'
        code, text = self.q.popleft()
        return f'{code},"{text}"'

    def clear(self) -> None:
        self.q.clear()


@dataclass(frozen=True)
class _Node:
    long: str
    short: str
    optional: bool
    suffix: bool


_SPEC_TOKEN = re.compile(r'(\[)?:?([A-Za-z*][A-Za-z0-9*]*?)(#)?(\])?(?=[:\[]|$)')


def _compile(spec: str) -> tuple[_Node, ...]:
    nodes = []
    pos = 0
    spec = spec.strip()
    while pos < len(spec):
        m = _SPEC_TOKEN.match(spec, pos)
        if not m or m.end() == pos:
            raise ValueError(f'bad command spec {spec!r} at {pos}')
        opt = bool(m.group(1))
        word = m.group(2)
        short = ''.join(ch for ch in word if ch.isupper() or ch.isdigit() or ch == '*') or word.upper()
        nodes.append(_Node(word.upper(), short.upper(), opt, bool(m.group(3))))
        pos = m.end()
    return tuple(nodes)


Handler = Callable[['Call'], 'str | None']


@dataclass
class Command:
    spec: str
    query: bool
    handler: Handler
    nodes: tuple[_Node, ...] = field(default=())


@dataclass
class Call:
    """What a handler gets: parameters (strings) and numeric node suffixes, in order."""

    header: str
    params: list[str]
    suffixes: list[int]
    context: object

    def nparams(self, lo: int, hi: int | None = None) -> None:
        hi = lo if hi is None else hi
        if len(self.params) < lo:
            raise ScpiError(-109, self.header)
        if len(self.params) > hi:
            raise ScpiError(-108, self.header)

    def suffix(self, i: int = 0, default: int = 1) -> int:
        return self.suffixes[i] if i < len(self.suffixes) and self.suffixes[i] >= 0 else default


_UNIT_SCALE = {'': 1.0, 'A': 1.0, 'MA': 1e-3, 'UA': 1e-6, 'V': 1.0, 'MV': 1e-3, 'S': 1.0,
               'MS': 1e-3, 'W': 1.0, 'C': 1.0, 'CEL': 1.0, 'OHM': 1.0}
_NUM = re.compile(r'^\s*([+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)\s*([A-Za-z]*)\s*$')


def number(p: str, lo: float | None = None, hi: float | None = None, *,
           default: float | None = None) -> float:
    """A SCPI numeric parameter with MIN/MAX/DEF and unit suffixes; -104/-222 on error."""
    u = p.strip().upper()
    if u in ('MIN', 'MINIMUM') and lo is not None:
        return lo
    if u in ('MAX', 'MAXIMUM') and hi is not None:
        return hi
    if u in ('DEF', 'DEFAULT') and default is not None:
        return default
    m = _NUM.match(p)
    if not m:
        raise ScpiError(-104, p[:20])
    unit = m.group(2).upper()
    if unit not in _UNIT_SCALE:
        raise ScpiError(-104, p[:20])
    value = float(m.group(1)) * _UNIT_SCALE[unit]
    if (lo is not None and value < lo - 1e-12) or (hi is not None and value > hi + 1e-12):
        raise ScpiError(-222, p[:20])
    return value


def boolean(p: str) -> bool:
    u = p.strip().upper()
    if u in ('ON', '1'):
        return True
    if u in ('OFF', '0'):
        return False
    raise ScpiError(-224, p[:20])


def _split_units(message: str) -> list[str]:
    if '"' not in message and "'" not in message:
        return message.split(';')
    out, cur, quote = [], [], None
    for ch in message:
        if quote:
            cur.append(ch)
            if ch == quote:
                quote = None
        elif ch in ('"', "'"):
            quote = ch
            cur.append(ch)
        elif ch == ';':
            out.append(''.join(cur))
            cur = []
        else:
            cur.append(ch)
    out.append(''.join(cur))
    return out


def _split_params(text: str) -> list[str]:
    text = text.strip()
    if not text:
        return []
    return [p.strip() for p in text.split(',')]


_HEADER_CHARS = re.compile(r'^[A-Za-z0-9_:*?]+$')
_SUFFIX = re.compile(r'^([A-Z_]+?)(\d+)$')


class CommandTree:
    def __init__(self):
        self.commands: list[Command] = []
        self._cache: dict[tuple[str, bool], tuple[Command, list[int], int] | None] = {}

    def add(self, spec: str, handler: Handler, *, query: bool = False) -> None:
        self.commands.append(Command(spec, query, handler, _compile(spec)))
        self._cache.clear()

    def command(self, spec: str, *, query: bool = False):
        def deco(fn):
            self.add(spec, fn, query=query)
            return fn
        return deco

    @staticmethod
    def _match_tokens(nodes: tuple[_Node, ...], toks: list[str]) -> list[int] | None:
        n_nodes, n_toks = len(nodes), len(toks)

        def rec(i: int, j: int, suf: list[int]) -> list[int] | None:
            if j == n_nodes:
                return suf if i == n_toks else None
            node = nodes[j]
            if i < n_toks:
                tok = toks[i]
                num = -1
                if node.suffix:
                    m = _SUFFIX.match(tok)
                    if m:
                        tok, num = m.group(1), int(m.group(2))
                if tok == node.short or tok == node.long:
                    r = rec(i + 1, j + 1, suf + [num] if node.suffix else suf)
                    if r is not None:
                        return r
            if node.optional:
                return rec(i, j + 1, suf + [-1] if node.suffix else suf)
            return None

        return rec(0, 0, [])

    def resolve(self, header: str, query: bool) -> tuple[Command, list[int]] | None:
        key = (header, query)
        if key in self._cache:
            hit = self._cache[key]
            return None if hit is None else (hit[0], hit[1])
        toks = [t for t in header.split(':')]
        found = None
        if all(toks):
            for cmd in self.commands:
                if cmd.query != query:
                    continue
                suf = self._match_tokens(cmd.nodes, toks)
                if suf is not None:
                    found = (cmd, suf, 0)
                    break
        self._cache[key] = found
        return None if found is None else (found[0], found[1])


class ScpiSession:
    """Executes program messages against a :class:`CommandTree` with one error queue."""

    def __init__(self, tree: CommandTree, context: object, errors: ErrorQueue | None = None):
        self.tree = tree
        self.context = context
        self.errors = errors or ErrorQueue()
        self._cache: dict = {}

    def _lookup(self, prefix: tuple[str, ...], header: str):
        """(command, suffixes, new prefix) or (error code, text) for one header; cached."""
        key = (prefix, header)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        if not _HEADER_CHARS.match(header):
            hit = (-102, f'{ERROR_TEXT[-102]};{header[:20]}')
        else:
            query = header.endswith('?')
            h = header[:-1] if query else header
            if '?' in h:
                hit = (-102, f'{ERROR_TEXT[-102]};{header[:20]}')
            elif h.startswith('*'):
                r = self.tree.resolve(h, query)
                hit = (r[0], r[1], prefix) if r else None
            else:
                r = None
                if h.startswith(':'):
                    used = h = h[1:]
                    r = self.tree.resolve(h, query)
                else:
                    if prefix:
                        used = ':'.join(prefix + (h,))
                        r = self.tree.resolve(used, query)
                    if r is None:
                        used = h
                        r = self.tree.resolve(h, query)
                hit = (r[0], r[1], tuple(used.split(':')[:-1])) if r else None
            if hit is None:
                hit = (-113, f'{ERROR_TEXT[-113]};{header[:30]}')
        if len(self._cache) > 4096:
            self._cache.clear()
        self._cache[key] = hit
        return hit

    def execute(self, message: str) -> str | None:
        """Run one program message (no terminator); returns the response message or None."""
        replies: list[str] = []
        prefix: tuple[str, ...] = ()
        for unit in _split_units(message):
            parts = unit.split(None, 1)
            if not parts:
                continue
            hit = self._lookup(prefix, parts[0].upper())
            if isinstance(hit[0], int):
                self.errors.push(hit[0], hit[1])
                break
            cmd, suffixes, prefix = hit
            params = _split_params(parts[1]) if len(parts) > 1 else []
            try:
                reply = cmd.handler(Call(parts[0], params, list(suffixes), self.context))
            except ScpiError as exc:
                self.errors.push(exc.code, exc.text())
                if -199 <= exc.code <= -100:
                    break
                continue
            if cmd.query and reply is not None:
                replies.append(reply)
        return ';'.join(replies) if replies else None
