"""The bench emulator's control endpoint (``emulator:control``): lockstep time and saved state.

Emulator-only SCPI (``EMUL:TIME``, ``EMUL:STATE``); a real bench has no such endpoint, and the
bridge opens it only in lockstep on an emulated bench (``emulator_control``).
"""

from __future__ import annotations

import base64
import json
import zlib

from ..errors import InstrumentError
from ..interfaces import EmulatorControl
from .scpi import ScpiLink


def decode_state(blob: str) -> dict:
    """The emulator's EMUL:STATE blob (base64 of zlib-compressed JSON, emulator/frontends.py)."""
    try:
        return json.loads(zlib.decompress(base64.b64decode(blob, validate=True)))
    except Exception as exc:  # noqa: BLE001
        raise ValueError(f'not an emulator state blob ({exc.__class__.__name__}: {exc})') from exc


class ScpiEmulatorControl(EmulatorControl):
    def __init__(self, link: ScpiLink):
        self.link = link

    def set_time(self, t_s: float) -> float:
        return self.link.query_float(f'EMUL:TIME {t_s!r};:EMUL:TIME?')

    def get_state(self) -> str:
        blob = self.link.query('EMUL:STATE?').strip().strip('"')
        decode_state(blob)   # a readable state, or the error names it
        return blob

    def set_state(self, blob: str) -> float:
        want = decode_state(blob)['t_s']
        self.link.drain_errors()
        got = self.link.query_float(f'EMUL:STATE "{blob}";:EMUL:TIME?')
        errs = self.link.drain_errors()
        if errs or got != want:
            raise InstrumentError(f'emulator did not take the saved state (time {got!r} s, '
                                  f'saved {want!r} s; errors {errs})')
        return got

    def close(self) -> None:
        self.link.transport.close()
