"""The emulator's I/O: one selector loop serving TCP (127.0.0.1 only) and pty endpoints.

Single-threaded, so the bench needs no locks and lockstep runs are deterministic. Latency
(GPIB-like) is a per-endpoint delay before a message is processed, scheduled on the loop's timer
queue, so one slow endpoint never blocks another. Link faults per endpoint: ``drop`` (TCP: the
connections and the listener close, reconnects are refused; pty: as a pulled cable, nothing
answers), ``mute`` (requests are read and never answered), ``garbage`` (replies are replaced by
random bytes).
"""

from __future__ import annotations

import heapq
import itertools
import os
import selectors
import socket
import termios
import time
import tty
from dataclasses import dataclass, field

from .bench import Bench
from .frontends import (LOAD_IDN, SUPPLY_IDN, BK8500Frontend, Instrument, build_control_tree,
                        build_daq_tree, build_load_tree, build_logger_tree, build_supply_tree,
                        make_scpi_session)
from ..drivers.bk8500 import FRAME_LEN, START
from ..drivers.scpi_load import LOAD_DIALECTS

HOST = '127.0.0.1'


@dataclass
class Endpoint:
    name: str
    kind: str                        # 'scpi' | 'bk8500'
    session: object = None           # ScpiSession or BK8500Frontend
    latency_s: float = 0.0
    fault: str = ''
    tcp_port: int | None = None
    want_port: int = 0
    want_tcp: bool = True
    want_pty: bool = False
    listener: socket.socket | None = None
    pty_master: int | None = None
    pty_slave: int | None = None
    pty_path: str | None = None
    conns: list = field(default_factory=list)
    messages: int = 0


class Conn:
    def __init__(self, ep: Endpoint, sock: socket.socket | None = None, fd: int | None = None):
        self.ep = ep
        self.sock = sock
        self.fd = fd if fd is not None else sock.fileno()
        self.rx = bytearray()
        self.tx = bytearray()
        self.closed = False

    def recv(self) -> bytes:
        if self.sock is not None:
            return self.sock.recv(65536)
        return os.read(self.fd, 65536)

    def send(self, data: bytes) -> int:
        if self.sock is not None:
            return self.sock.send(data)
        return os.write(self.fd, data)


class EmulatorServer:
    def __init__(self, bench: Bench, *, load_persona: str = 'n3300a',
                 supply_persona: str = 'generic', ports: dict[str, int] | None = None,
                 pty: bool = True, latency: dict[str, float] | None = None,
                 bk_address: int = 0):
        self.bench = bench
        self.sel = selectors.DefaultSelector()
        self.timers: list = []
        self._seq = itertools.count()
        self.stop_reason = ''
        self.load_persona = ''
        ports = ports or {}
        latency = latency or {}
        self.endpoints: dict[str, Endpoint] = {}
        specs = [('load', 'scpi', True), ('bk8500', 'bk8500', True), ('supply', 'scpi', True),
                 ('daq', 'scpi', True), ('logger', 'scpi', False), ('control', 'scpi', False)]
        for name, kind, with_pty in specs:
            self.endpoints[name] = Endpoint(name, kind, want_port=ports.get(name, 0),
                                            want_pty=pty and with_pty,
                                            latency_s=latency.get(name, 0.0))
        self.set_load_persona(load_persona)
        sup = Instrument(bench, SUPPLY_IDN[supply_persona], self, 'supply', supply_persona)
        self.endpoints['supply'].session = make_scpi_session(build_supply_tree(supply_persona), sup)
        daq = Instrument(bench, 'HAIL,EMU-DAQ,HAILEMU10,1.0', self, 'daq', 'daq')
        self.endpoints['daq'].session = make_scpi_session(build_daq_tree(), daq)
        log = Instrument(bench, 'HAIL,EMU-LOGGER,HAILEMU11,1.0', self, 'logger', 'logger')
        self.endpoints['logger'].session = make_scpi_session(build_logger_tree(), log)
        ctl = Instrument(bench, 'HAIL,EMU-CONTROL,HAILEMU12,1.0', self, 'control', 'control')
        self.endpoints['control'].session = make_scpi_session(build_control_tree(), ctl)
        self.endpoints['bk8500'].session = BK8500Frontend(bench, bk_address)
        for ep in self.endpoints.values():
            if ep.want_tcp:
                self._listen(ep)
            if ep.want_pty:
                self._open_pty(ep)

    # ------------------------------------------------------------------------ setup
    def set_load_persona(self, persona: str) -> None:
        tree = build_load_tree(persona)     # raises ValueError for unknown names
        inst = Instrument(self.bench, LOAD_IDN[persona], self, 'load', persona)
        self.endpoints['load'].session = make_scpi_session(tree, inst)
        self.load_persona = persona
        # the 6060B's rear programming input always sums with the setpoint
        self.bench.load.ext_always = LOAD_DIALECTS[persona].analog_always_on
        self.bench.changed()

    def _listen(self, ep: Endpoint) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind((HOST, ep.tcp_port or ep.want_port))
        s.listen(8)
        s.setblocking(False)
        ep.listener = s
        ep.tcp_port = s.getsockname()[1]
        self.sel.register(s, selectors.EVENT_READ, ('listen', ep))

    def _open_pty(self, ep: Endpoint) -> None:
        master, slave = os.openpty()
        tty.setraw(slave, termios.TCSANOW)
        os.set_blocking(master, False)
        ep.pty_master, ep.pty_slave = master, slave
        ep.pty_path = os.ttyname(slave)
        conn = Conn(ep, fd=master)
        ep.conns.append(conn)
        self.sel.register(master, selectors.EVENT_READ, ('conn', conn))

    def describe(self) -> dict:
        return {
            'pid': os.getpid(),
            'host': HOST,
            'load_persona': self.load_persona,
            'endpoints': {n: {'tcp': ep.tcp_port, 'pty': ep.pty_path}
                          for n, ep in self.endpoints.items()},
        }

    # ------------------------------------------------------------------------ faults
    def set_link_fault(self, name: str, kind: str) -> None:
        ep = self.endpoints[name]
        ep.fault = kind
        if kind == 'drop':
            for conn in list(ep.conns):
                if conn.sock is not None:
                    self._close(conn)
            if ep.listener is not None:
                self.sel.unregister(ep.listener)
                ep.listener.close()
                ep.listener = None

    def clear_link_faults(self) -> None:
        for ep in self.endpoints.values():
            ep.fault = ''
            if ep.want_tcp and ep.listener is None:
                self._listen(ep)

    def request_stop(self, reason: str) -> None:
        self.stop_reason = self.stop_reason or reason

    # ------------------------------------------------------------------------ loop
    def _close(self, conn: Conn) -> None:
        if conn.closed:
            return
        conn.closed = True
        try:
            self.sel.unregister(conn.fd)
        except (KeyError, ValueError):
            pass
        if conn.sock is not None:
            conn.sock.close()
        if conn in conn.ep.conns:
            conn.ep.conns.remove(conn)

    def _accept(self, ep: Endpoint) -> None:
        try:
            sock, _ = ep.listener.accept()
        except (BlockingIOError, OSError):
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn = Conn(ep, sock)
        ep.conns.append(conn)
        self.sel.register(sock, selectors.EVENT_READ, ('conn', conn))

    def _read(self, conn: Conn) -> None:
        try:
            data = conn.recv()
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b''
        if not data:
            if conn.sock is not None:
                self._close(conn)
            return
        ep = conn.ep
        if ep.fault == 'drop' and conn.sock is None:
            return          # pulled cable on a serial line
        conn.rx.extend(data)
        for msg in self._split(conn):
            if ep.latency_s > 0:
                heapq.heappush(self.timers, (time.monotonic() + ep.latency_s, next(self._seq),
                                             conn, msg))
            else:
                self._process(conn, msg)

    def _split(self, conn: Conn):
        if conn.ep.kind == 'scpi':
            while True:
                i = conn.rx.find(b'\n')
                if i < 0:
                    if len(conn.rx) > 1 << 20:
                        conn.rx.clear()
                    return
                line = bytes(conn.rx[:i])
                del conn.rx[: i + 1]
                yield line
        else:
            while True:
                j = conn.rx.find(bytes([START]))
                if j < 0:
                    conn.rx.clear()
                    return
                if j:
                    del conn.rx[:j]
                if len(conn.rx) < FRAME_LEN:
                    return
                frame = bytes(conn.rx[:FRAME_LEN])
                del conn.rx[:FRAME_LEN]
                yield frame

    def _process(self, conn: Conn, msg: bytes) -> None:
        if conn.closed:
            return
        ep = conn.ep
        ep.messages += 1
        if ep.fault in ('mute', 'drop'):
            return
        if ep.kind == 'scpi':
            text = msg.decode('ascii', 'replace').rstrip('\r')
            reply = ep.session.execute(text)
            out = None if reply is None else reply.encode('ascii') + b'\n'
        else:
            out = ep.session.handle(msg)
        if out is None:
            return
        if ep.fault == 'garbage':
            out = bytes(self.bench.rng.integers(128, 256, size=max(4, len(out) - 1),
                                                dtype='uint8').tolist())
            if ep.kind == 'scpi':
                out += b'\n'
            else:
                out = (out * 26)[:26]
        self._send(conn, out)

    def _send(self, conn: Conn, data: bytes) -> None:
        if conn.tx:
            conn.tx.extend(data)
            return
        try:
            n = conn.send(data)
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError:
            self._close(conn)
            return
        if n < len(data):
            conn.tx.extend(data[n:])
            self.sel.modify(conn.fd, selectors.EVENT_READ | selectors.EVENT_WRITE, ('conn', conn))

    def _flush(self, conn: Conn) -> None:
        try:
            n = conn.send(bytes(conn.tx))
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._close(conn)
            return
        del conn.tx[:n]
        if not conn.tx:
            self.sel.modify(conn.fd, selectors.EVENT_READ, ('conn', conn))

    def run(self, tick_s: float = 0.1) -> str:
        next_tick = time.monotonic() + tick_s
        while not self.stop_reason:
            now = time.monotonic()
            timeout = next_tick - now
            if self.timers:
                timeout = min(timeout, self.timers[0][0] - now)
            events = self.sel.select(max(0.0, timeout))
            for key, mask in events:
                what, obj = key.data
                if what == 'listen':
                    self._accept(obj)
                else:
                    if mask & selectors.EVENT_WRITE:
                        self._flush(obj)
                    if mask & selectors.EVENT_READ:
                        self._read(obj)
            now = time.monotonic()
            while self.timers and self.timers[0][0] <= now:
                _, _, conn, msg = heapq.heappop(self.timers)
                self._process(conn, msg)
            if now >= next_tick:
                next_tick = now + tick_s
                if not self.bench.lockstep:
                    self.bench.now()     # keep the pack and the 2 s logger going
        return self.stop_reason

    def close(self) -> None:
        for ep in self.endpoints.values():
            for conn in list(ep.conns):
                if conn.sock is not None:
                    self._close(conn)
            if ep.listener is not None:
                ep.listener.close()
            for fd in (ep.pty_master, ep.pty_slave):
                if fd is not None:
                    try:
                        os.close(fd)
                    except OSError:
                        pass
        self.sel.close()
