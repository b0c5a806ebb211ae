"""Byte transports under the drivers.

A driver formats whole messages and hands bytes to a transport; the transport moves them. Three
implementations share one interface:

* :class:`VisaTransport` -- any pyvisa resource string (``TCPIP::host::port::SOCKET``,
  ``GPIB0::5::INSTR``, ``USB0::...::INSTR``, ``ASRL/dev/pts/3::INSTR``,
  ``ASRLsocket://127.0.0.1:5025::INSTR``), through the same code;
* :class:`SerialTransport` -- pyserial ``serial_for_url`` (a device path, a pty, or
  ``socket://host:port``) for binary protocols such as BK 8500 frames;
* :class:`ScriptedTransport` -- a script of exact expected writes and canned replies, for
  protocol tests (the pattern of PyMeasure's ``expected_protocol``).

All errors are mapped to :mod:`hail_hw_bridge.errors` types naming the resource.
"""

from __future__ import annotations

import socket
import time
from typing import Protocol

from .errors import LinkError, LinkTimeout, ProtocolError


class ByteTransport(Protocol):
    resource: str

    def write(self, data: bytes) -> None: ...

    def read_until(self, term: bytes) -> bytes: ...

    def read_exact(self, count: int) -> bytes: ...

    def discard_input(self) -> None: ...

    def close(self) -> None: ...


# --------------------------------------------------------------------------------------------
# pyvisa


def set_tcp_nodelay(resource) -> bool:
    """Set TCP_NODELAY on a pyvisa-py TCPIP SOCKET session; returns True if it was set.

    pyvisa-py 0.8.1 never sets it and ``set_visa_attribute(VI_ATTR_TCPIP_NODELAY)`` raises, so
    a write followed by a query costs ~44 ms (Nagle + delayed ACK). The session object's socket
    is private: the access is guarded, and on any other backend (NI-VISA, Keysight) this is a
    no-op that returns False (those set the option themselves or honour the attribute).
    """
    try:
        session = resource.visalib.sessions[resource.session]
        sock = getattr(session, 'interface', None)
        if isinstance(sock, socket.socket):
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            return sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY) != 0
    except Exception:  # noqa: BLE001 - private access, any failure means "not available"
        return False
    return False


def _peer_closed(resource) -> bool:
    """True when a pyvisa-py TCP session's peer has closed (pyvisa-py reports it as a timeout)."""
    try:
        session = resource.visalib.sessions[resource.session]
        sock = getattr(session, 'interface', None)
        if not isinstance(sock, socket.socket):
            return False
        data = sock.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT)
        return data == b''
    except BlockingIOError:
        return False
    except OSError:
        return True
    except Exception:  # noqa: BLE001
        return False


class VisaTransport:
    """A message-based pyvisa resource moved as raw bytes (``write_raw``/``read_raw``)."""

    def __init__(self, resource: str, *, timeout_s: float = 1.0, read_term: bytes = b'\n',
                 visa_library: str = '@py', baud_rate: int | None = None,
                 resource_manager=None):
        import pyvisa

        self.resource = resource
        self._pyvisa = pyvisa
        self._read_term = read_term
        self.nodelay = False
        try:
            self._rm = resource_manager or pyvisa.ResourceManager(visa_library)
            self._res = self._rm.open_resource(resource, open_timeout=int(timeout_s * 1000))
            self._res.timeout = int(timeout_s * 1000)
            self._res.read_termination = read_term.decode('ascii') if read_term else None
            self._res.write_termination = ''
            if baud_rate is not None and hasattr(self._res, 'baud_rate'):
                self._res.baud_rate = baud_rate
        except Exception as exc:  # noqa: BLE001 - pyvisa-py raises bare Exception on connect
            raise LinkError(f'{resource}: cannot open: {exc}') from exc
        if resource.upper().startswith('TCPIP') and resource.upper().endswith('SOCKET'):
            self.nodelay = set_tcp_nodelay(self._res)

    def _fail(self, op: str, exc: BaseException):
        errors = self._pyvisa.errors
        if isinstance(exc, errors.VisaIOError):
            if exc.error_code == self._pyvisa.constants.StatusCode.error_timeout:
                if _peer_closed(self._res):
                    return LinkError(f'{self.resource}: {op}: connection closed by the instrument')
                return LinkTimeout(f'{self.resource}: {op}: no reply within '
                                   f'{self._res.timeout} ms')
            return LinkError(f'{self.resource}: {op}: {exc}')
        if isinstance(exc, (ConnectionRefusedError,)):
            return LinkError(f'{self.resource}: {op}: connection refused')
        if isinstance(exc, OSError):
            return LinkError(f'{self.resource}: {op}: {exc.__class__.__name__}: {exc}')
        return LinkError(f'{self.resource}: {op}: {exc.__class__.__name__}: {exc}')

    def write(self, data: bytes) -> None:
        try:
            self._res.write_raw(data)
        except Exception as exc:  # noqa: BLE001
            raise self._fail(f'write {data!r}', exc) from exc

    def read_until(self, term: bytes) -> bytes:
        try:
            data = self._res.read_raw()
        except Exception as exc:  # noqa: BLE001
            raise self._fail('read', exc) from exc
        if not data.endswith(term):
            raise ProtocolError(f'{self.resource}: reply {data[:60]!r} is not terminated')
        return data

    def read_exact(self, count: int) -> bytes:
        try:
            data = self._res.read_bytes(count)
        except Exception as exc:  # noqa: BLE001
            raise self._fail(f'read {count} bytes', exc) from exc
        return bytes(data)

    def discard_input(self) -> None:
        try:
            self._res.clear()
        except Exception:  # noqa: BLE001 - best effort
            pass

    def close(self) -> None:
        try:
            self._res.close()
        except Exception:  # noqa: BLE001
            pass


# --------------------------------------------------------------------------------------------
# pyserial


class SerialTransport:
    """pyserial ``serial_for_url``: a device, a pty path or ``socket://127.0.0.1:PORT``."""

    def __init__(self, url: str, *, baud_rate: int = 9600, timeout_s: float = 1.0):
        import serial

        self.resource = url
        self._serial_mod = serial
        self._timeout_s = timeout_s
        try:
            self._ser = serial.serial_for_url(url, baudrate=baud_rate, timeout=timeout_s,
                                              write_timeout=timeout_s)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise LinkError(f'{url}: cannot open: {exc}') from exc
        sock = getattr(self._ser, '_socket', None)
        if isinstance(sock, socket.socket):  # socket:// URLs: same Nagle issue as pyvisa-py
            try:
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            except OSError:
                pass

    def write(self, data: bytes) -> None:
        try:
            n = self._ser.write(data)
            self._ser.flush()
        except (self._serial_mod.SerialException, OSError) as exc:
            raise LinkError(f'{self.resource}: write: {exc}') from exc
        if n is not None and n != len(data):
            raise LinkError(f'{self.resource}: write: {n} of {len(data)} bytes sent')

    def read_exact(self, count: int) -> bytes:
        deadline = time.monotonic() + self._timeout_s
        buf = bytearray()
        try:
            while len(buf) < count:
                chunk = self._ser.read(count - len(buf))
                if chunk:
                    buf.extend(chunk)
                elif time.monotonic() >= deadline:
                    break
        except (self._serial_mod.SerialException, OSError) as exc:
            raise LinkError(f'{self.resource}: read: {exc}') from exc
        if len(buf) < count:
            if buf:
                raise LinkTimeout(f'{self.resource}: read: {len(buf)} of {count} bytes within '
                                  f'{self._timeout_s} s: {bytes(buf)!r}')
            raise LinkTimeout(f'{self.resource}: read: no reply within {self._timeout_s} s')
        return bytes(buf)

    def read_until(self, term: bytes) -> bytes:
        try:
            data = self._ser.read_until(term)
        except (self._serial_mod.SerialException, OSError) as exc:
            raise LinkError(f'{self.resource}: read: {exc}') from exc
        if not data.endswith(term):
            raise LinkTimeout(f'{self.resource}: read: no terminated reply within '
                              f'{self._timeout_s} s: {data[:60]!r}')
        return data

    def discard_input(self) -> None:
        try:
            self._ser.reset_input_buffer()
        except Exception:  # noqa: BLE001
            pass

    def close(self) -> None:
        try:
            self._ser.close()
        except Exception:  # noqa: BLE001
            pass


# --------------------------------------------------------------------------------------------
# scripted (protocol tests)


class ScriptMismatch(AssertionError):
    pass


class ScriptedTransport:
    """Replays a script of ``(expected_write_bytes, reply_bytes_or_None)`` pairs.

    Every write must equal the next expected bytes exactly; a read returns the reply of the last
    matched write. ``done()`` asserts the whole script was consumed. A reply of
    :class:`Exception` instance is raised instead (to script link failures).
    """

    def __init__(self, script, resource: str = 'scripted'):
        self.resource = resource
        self._script = list(script)
        self._pos = 0
        self._pending = b''
        self.writes: list[bytes] = []

    def write(self, data: bytes) -> None:
        self.writes.append(data)
        if self._pos >= len(self._script):
            raise ScriptMismatch(f'unexpected extra write {data!r}')
        expected, reply = self._script[self._pos]
        if data != expected:
            raise ScriptMismatch(f'step {self._pos}: wrote {data!r}, expected {expected!r}')
        self._pos += 1
        if isinstance(reply, BaseException):
            raise reply
        self._pending += reply or b''

    def _take(self, n: int) -> bytes:
        out, self._pending = self._pending[:n], self._pending[n:]
        return out

    def read_until(self, term: bytes) -> bytes:
        i = self._pending.find(term)
        if i < 0:
            raise LinkTimeout(f'{self.resource}: read: no scripted reply (pending {self._pending!r})')
        return self._take(i + len(term))

    def read_exact(self, count: int) -> bytes:
        if len(self._pending) < count:
            raise LinkTimeout(f'{self.resource}: read: {len(self._pending)} of {count} bytes')
        return self._take(count)

    def discard_input(self) -> None:
        self._pending = b''

    def close(self) -> None:
        pass

    def done(self) -> None:
        if self._pos != len(self._script):
            raise ScriptMismatch(f'script not finished: next expected '
                                 f'{self._script[self._pos][0]!r}')
