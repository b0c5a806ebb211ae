"""Counts RTPS (DDS) packets per network interface for the test session: the loopback guard.

Run as a separate process (so its packet loop never competes with tests for a GIL):
    python loopback_guard.py REPORT.json
Prints 'ready' once capturing; on SIGTERM/SIGINT writes {"outgoing_rtps": {ifname: n}, "loopback_rtps": n}
and exits. Needs CAP_NET_RAW (root); without it prints 'unavailable: <reason>' and exits 3.
An AF_PACKET socket sees every interface of this network namespace, both directions.
"""

import json
import signal
import socket
import struct
import sys

ETH_P_ALL = 0x0003
PACKET_OUTGOING = 4


def rtps_payload(frame: bytes) -> bool:
    if len(frame) < 14:
        return False
    ethertype = struct.unpack_from('!H', frame, 12)[0]
    off = 14
    if ethertype == 0x8100 and len(frame) >= 18:  # VLAN tag
        ethertype = struct.unpack_from('!H', frame, 16)[0]
        off = 18
    if ethertype == 0x0800:
        if len(frame) < off + 20:
            return False
        ihl = (frame[off] & 0x0F) * 4
        if frame[off + 9] != 17:
            return False
        udp = off + ihl
    elif ethertype == 0x86DD:
        if len(frame) < off + 40 or frame[off + 6] != 17:
            return False
        udp = off + 40
    else:
        return False
    return frame[udp + 8:udp + 12] == b'RTPS'


def main() -> int:
    report_path = sys.argv[1]
    try:
        sock = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETH_P_ALL))
    except (PermissionError, OSError) as e:
        print(f'unavailable: {e}', flush=True)
        return 3
    sock.settimeout(0.2)
    outgoing: dict[str, int] = {}
    seen_any: dict[str, int] = {}
    loopback = 0
    stop = False

    def on_signal(*_):
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    print('ready', flush=True)
    while not stop:
        try:
            frame, addr = sock.recvfrom(65535)
        except socket.timeout:
            continue
        except InterruptedError:
            continue
        if not rtps_payload(frame):
            continue
        ifname, pkttype = addr[0], addr[2]
        if ifname == 'lo':
            loopback += 1
        else:
            seen_any[ifname] = seen_any.get(ifname, 0) + 1
            if pkttype == PACKET_OUTGOING:
                outgoing[ifname] = outgoing.get(ifname, 0) + 1
    with open(report_path, 'w') as f:
        json.dump({'outgoing_rtps': outgoing, 'any_rtps_off_loopback': seen_any,
                   'loopback_rtps': loopback}, f)
    return 0


if __name__ == '__main__':
    sys.exit(main())
