"""Start ``hail-bench`` as a child process and talk to it (tests, bench scripts, the bridge).

    with EmulatorProcess(['--imperfections', 'seed']) as emu:
        res = emu.resource('load')           # 'TCPIP::127.0.0.1::PORT::SOCKET'
        pty = emu.resource('load', 'pty')    # 'ASRL/dev/pts/N::INSTR'
        emu.control('EMUL:FAULT:DROP load')

Always stopped by PID (SIGTERM, then SIGKILL).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

from ..drivers.scpi import ScpiLink
from ..transport import VisaTransport


class EmulatorProcess:
    def __init__(self, args: list[str] | None = None, *, start_timeout_s: float = 30.0,
                 env: dict | None = None):
        self.args = list(args or [])
        self.start_timeout_s = start_timeout_s
        self.env = env
        self.proc: subprocess.Popen | None = None
        self.info: dict = {}
        self.lines: list[str] = []
        self._ctl: ScpiLink | None = None
        self._reader: threading.Thread | None = None

    @property
    def pid(self) -> int:
        return self.proc.pid

    def start(self) -> 'EmulatorProcess':
        self.proc = subprocess.Popen([sys.executable, '-m', 'hail_hw_bridge.emulator', *self.args],
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, text=True, env=self.env)
        deadline = time.monotonic() + self.start_timeout_s
        while True:
            line = self.proc.stdout.readline()
            if not line:
                rc = self.proc.wait(5)
                raise RuntimeError(f'hail-bench exited (rc={rc}) before it was ready: '
                                   + ''.join(self.lines[-20:]))
            self.lines.append(line)
            if line.startswith('{'):
                self.info = json.loads(line)
                break
            if time.monotonic() > deadline:
                self.stop()
                raise RuntimeError('hail-bench did not print its endpoints in time')
        self._reader = threading.Thread(target=self._drain, daemon=True)
        self._reader.start()
        return self

    def _drain(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line)

    def endpoint(self, name: str) -> dict:
        return self.info['endpoints'][name]

    def port(self, name: str) -> int:
        return self.endpoint(name)['tcp']

    def resource(self, name: str, via: str = 'tcp') -> str:
        ep = self.endpoint(name)
        if via == 'tcp':
            return f"TCPIP::127.0.0.1::{ep['tcp']}::SOCKET"
        if via == 'pty':
            return f"ASRL{ep['pty']}::INSTR"
        if via == 'asrlsocket':
            return f"ASRLsocket://127.0.0.1:{ep['tcp']}::INSTR"
        raise ValueError(via)

    def serial_url(self, name: str, via: str = 'pty') -> str:
        ep = self.endpoint(name)
        return ep['pty'] if via == 'pty' else f"socket://127.0.0.1:{ep['tcp']}"

    def control(self, msg: str) -> str | None:
        """Send an emulator-only command; returns the reply for queries."""
        if self._ctl is None:
            self._ctl = ScpiLink(VisaTransport(self.resource('control'), timeout_s=5.0))
        if '?' in msg:
            return self._ctl.query(msg)
        self._ctl.write(msg)
        errs = self._ctl.drain_errors()
        if errs:
            raise RuntimeError(f'emulator rejected {msg!r}: {errs}')
        return None

    def load_state(self) -> tuple[bool, float, float, str]:
        on, sp, i, tripped = self.control('EMUL:LOAD?').split(',', 3)
        return on == '1', float(sp), float(i), tripped.strip('"')

    def pack_state(self) -> dict:
        keys = ('t_s', 'soc', 'temperature_c', 'v_term', 'i_pack', 'i_load', 'i_supply')
        return dict(zip(keys, (float(v) for v in self.control('EMUL:PACK?').split(',')),
                        strict=True))

    def stop(self, timeout: float = 10.0) -> int | None:
        if self._ctl is not None:
            self._ctl.transport.close()
            self._ctl = None
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                os.kill(self.proc.pid, signal.SIGKILL)
                self.proc.wait(30)
        if self._reader is not None:
            self._reader.join(2)
        return self.proc.returncode

    def __enter__(self) -> 'EmulatorProcess':
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
