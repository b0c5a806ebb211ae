"""Read a running HAIL trial with plain DDS (Eclipse Cyclone DDS), no ROS needed.

    pip install cyclonedds==11.0.1
    ROS_DOMAIN_ID=<the trial's> python examples/cyclonedds_pack_state.py [--topic /hail/sim/pack_state]
        [--count N] [--seconds S] [--interface lo] [--peer 127.0.0.1]

Prints one JSON line per sample of a sensor_msgs/BatteryState topic (the fields as on the wire:
`current` is NEGATIVE when discharging, charge and capacity in Ah). How ROS names map to DDS
(docs/contract.md): ROS topic /a/b is DDS topic rt/a/b; sensor_msgs/msg/BatteryState is DDS type
sensor_msgs::msg::dds_::BatteryState_, whose members, in order, are declared below. The DDS domain
is the ROS_DOMAIN_ID.

Like every HAIL process this stays on loopback by default (interface lo, no multicast, unicast
discovery to 127.0.0.1); give --interface and --peer to read a trial on another machine
(docs/remote.md).
"""

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import float32, int32, sequence, uint8, uint32
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic


# Cyclone reads CYCLONEDDS_URI when the first participant is made (in main), not at import.

@dataclass
class Time(IdlStruct, typename='builtin_interfaces::msg::dds_::Time_'):
    sec: int32
    nanosec: uint32


@dataclass
class Header(IdlStruct, typename='std_msgs::msg::dds_::Header_'):
    stamp: Time
    frame_id: str


@dataclass
class BatteryState(IdlStruct, typename='sensor_msgs::msg::dds_::BatteryState_'):
    header: Header
    voltage: float32
    temperature: float32
    current: float32
    charge: float32
    capacity: float32
    design_capacity: float32
    percentage: float32
    power_supply_status: uint8
    power_supply_health: uint8
    power_supply_technology: uint8
    present: bool
    cell_voltage: sequence[float32]
    cell_temperature: sequence[float32]
    location: str
    serial_number: str


def cyclone_config(interface: str, peers: list[str]) -> str:
    peer_xml = ''.join(f'<Peer address="{p}"/>' for p in peers)
    return ('<CycloneDDS><Domain id="any"><General><Interfaces>'
            f'<NetworkInterface name="{interface}"/></Interfaces><AllowMulticast>false</AllowMulticast>'
            f'</General><Discovery><Peers>{peer_xml}</Peers><ParticipantIndex>auto</ParticipantIndex>'
            '<MaxAutoParticipantIndex>100</MaxAutoParticipantIndex>'
            # re-announce every second: a HAIL node started later learns of this reader within 1 s
            '<SPDPInterval>1s</SPDPInterval></Discovery></Domain></CycloneDDS>')


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--topic', default='/hail/sim/pack_state', help='a BatteryState topic (ROS name)')
    ap.add_argument('--count', type=int, default=0, help='exit after N samples (0 = no limit)')
    ap.add_argument('--seconds', type=float, default=10.0, help='exit after S seconds (default 10)')
    ap.add_argument('--interface', default='lo')
    ap.add_argument('--peer', action='append', help='discovery peer address (default 127.0.0.1)')
    args = ap.parse_args(argv)
    # before the first participant: Cyclone reads its configuration then
    os.environ['CYCLONEDDS_URI'] = cyclone_config(args.interface, args.peer or ['127.0.0.1'])

    participant = DomainParticipant(int(os.environ.get('ROS_DOMAIN_ID', '0')))
    topic = Topic(participant, 'rt' + args.topic, BatteryState)
    # reliable, deep history: HAIL's writers are reliable; this reader takes every sample
    reader = DataReader(participant, topic, qos=Qos(Policy.Reliability.Reliable(max_blocking_time=10**8),
                                                    Policy.History.KeepLast(1000)))
    n = _print_samples(reader, BatteryState, args, time.monotonic() + args.seconds)
    print(f'{n} samples', file=sys.stderr)
    return 0 if n else 1


def _print_samples(reader, sample_type, args, end: float) -> int:
    n = 0
    try:
        while time.monotonic() < end and not (args.count and n >= args.count):
            for s in reader.take(N=100):
                if not isinstance(s, sample_type):  # an invalid sample: a writer went away
                    continue
                n += 1
                print(json.dumps({
                    'topic': args.topic, 'stamp_ns': s.header.stamp.sec * 10**9 + s.header.stamp.nanosec,
                    'frame_id': s.header.frame_id, 'voltage': s.voltage, 'current': s.current,
                    'percentage': s.percentage, 'charge': s.charge, 'capacity': s.capacity,
                    'temperature': s.temperature, 'health': s.power_supply_health}), flush=True)
                if args.count and n >= args.count:
                    break
            time.sleep(0.01)
    except KeyboardInterrupt:  # Ctrl-C / SIGINT: a normal way to stop
        pass
    return n


if __name__ == '__main__':
    sys.exit(main())
