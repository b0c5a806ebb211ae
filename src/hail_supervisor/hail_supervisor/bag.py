"""Crash-tolerant rosbag2 (MCAP) writing on top of rosbags (no rclpy).

A bag is written as a sequence of segments. Each segment is a complete MCAP file written by
rosbags; when it closes (every `segment_s` seconds of wall time, and at close) it is moved into
the bag directory and the bag's metadata.yaml is atomically rewritten to list every closed
segment. So if the recorder is killed, the bag on disk is a valid multi-file rosbag2 bag (readable
by rosbags and by `ros2 bag`) holding everything up to the last segment close: that is the flush
period. The unfinished segment is left in `.partial/` inside the bag directory.
"""

from __future__ import annotations

import os
import shutil
import time
from dataclasses import dataclass
from io import StringIO
from pathlib import Path

from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from ruamel.yaml import YAML

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)  # Stores.LATEST is Kilted in rosbags 0.11.9
BAG_VERSION = 9


@dataclass
class _Topic:
    name: str
    msgtype: str
    count: int = 0  # across all closed segments and the open one


class SegmentedBagWriter:
    """Writes raw CDR messages into a crash-tolerant rosbag2 MCAP bag at `path`."""

    def __init__(self, path: str | os.PathLike, segment_s: float = 10.0,
                 custom_data: dict[str, str] | None = None, clock=time.monotonic):
        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(f'bag {self.path} exists already; refusing to overwrite it')
        if segment_s <= 0:
            raise ValueError(f'segment_s must be > 0, got {segment_s}')
        self.segment_s = float(segment_s)
        self.custom_data = {str(k): str(v) for k, v in (custom_data or {}).items()}
        self._clock = clock
        self.path.mkdir(parents=True)
        self._topics: dict[str, _Topic] = {}
        self._closed_meta: list[dict] = []
        self._seg_index = 0
        self._writer: Writer | None = None
        self._conns: dict[str, object] = {}
        self._seg_started = 0.0
        self._seg_count = 0
        self.closed = False

    # -- public -------------------------------------------------------------------------------
    def add_topic(self, name: str, msgtype: str) -> None:
        """Registers a topic (ROS type name like 'sensor_msgs/msg/BatteryState')."""
        if name in self._topics:
            if self._topics[name].msgtype != msgtype:
                raise ValueError(f'{name} registered as {self._topics[name].msgtype}, not {msgtype}')
            return
        TYPESTORE.hash_rihs01(msgtype)  # raises early for an unknown type
        self._topics[name] = _Topic(name, msgtype)
        if self._writer is not None:
            self._conns[name] = self._writer.add_connection(name, msgtype, typestore=TYPESTORE)

    def write(self, name: str, t_ns: int, cdr: bytes) -> None:
        if self.closed:
            raise RuntimeError(f'bag {self.path} is closed')
        if self._writer is None:
            self._open_segment()
        elif self._clock() - self._seg_started >= self.segment_s:
            self.flush()
            self._open_segment()
        self._writer.write(self._conns[name], int(t_ns), cdr)
        self._topics[name].count += 1
        self._seg_count += 1

    def flush(self) -> None:
        """Closes the open segment (if it holds messages) and publishes it in metadata.yaml."""
        if self._writer is None:
            return
        writer, self._writer = self._writer, None
        seg_dir = writer.path
        writer.close()
        mcap = next(seg_dir.glob('*.mcap'))
        meta = _load_metadata(seg_dir)
        shutil.move(str(mcap), self.path / mcap.name)
        shutil.rmtree(seg_dir)
        self._closed_meta.append(meta)
        self._write_metadata()

    def close(self) -> None:
        if self.closed:
            return
        self.flush()
        if not self._closed_meta:  # an empty bag is still a valid bag
            self._open_segment()
            self.flush()
        shutil.rmtree(self.path / '.partial', ignore_errors=True)
        self.closed = True

    @property
    def counts(self) -> dict[str, int]:
        return {t.name: t.count for t in self._topics.values()}

    @property
    def segments_closed(self) -> int:
        return len(self._closed_meta)

    def __enter__(self) -> 'SegmentedBagWriter':
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- internals ----------------------------------------------------------------------------
    def _open_segment(self) -> None:
        seg_dir = self.path / '.partial' / f'{self.path.name}_{self._seg_index}'
        seg_dir.parent.mkdir(exist_ok=True)
        self._seg_index += 1
        writer = Writer(seg_dir, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
        writer.open()
        self._conns = {t.name: writer.add_connection(t.name, t.msgtype, typestore=TYPESTORE)
                       for t in self._topics.values()}
        self._writer = writer
        self._seg_started = self._clock()
        self._seg_count = 0

    def _write_metadata(self) -> None:
        first = self._closed_meta[0]
        files = [f for m in self._closed_meta for f in m['files']]
        start = min(f['starting_time']['nanoseconds_since_epoch'] for f in files if f['message_count']) \
            if any(f['message_count'] for f in files) else 0
        end = max((f['starting_time']['nanoseconds_since_epoch'] + f['duration']['nanoseconds']
                   for f in files if f['message_count']), default=0)
        topics: dict[str, dict] = {}
        for m in self._closed_meta:
            for t in m['topics_with_message_count']:
                entry = topics.setdefault(t['topic_metadata']['name'],
                                          {'topic_metadata': t['topic_metadata'], 'message_count': 0})
                entry['message_count'] += t['message_count']
        info = dict(first)
        info.update({
            'relative_file_paths': [f['path'] for f in files],
            'files': files,
            'duration': {'nanoseconds': max(0, end - start)},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': sum(f['message_count'] for f in files),
            'topics_with_message_count': list(topics.values()),
            'custom_data': dict(self.custom_data) or None,
        })
        yaml = YAML(typ='safe')
        yaml.default_flow_style = False
        buf = StringIO()
        yaml.dump({'rosbag2_bagfile_information': info}, buf)
        tmp = self.path / 'metadata.yaml.tmp'
        with open(tmp, 'w', encoding='utf-8') as f:
            f.write(buf.getvalue())
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.path / 'metadata.yaml')


def _load_metadata(bag_dir: Path) -> dict:
    yaml = YAML(typ='safe')
    return yaml.load((bag_dir / 'metadata.yaml').read_text())['rosbag2_bagfile_information']


def read_bag(path: str | os.PathLike):
    """Yields (topic, msgtype, t_ns, decoded message) from a bag, in time order."""
    with Reader(path) as reader:
        for conn, t_ns, raw in reader.messages():
            yield conn.topic, conn.msgtype, t_ns, TYPESTORE.deserialize_cdr(raw, conn.msgtype)


def bag_custom_data(path: str | os.PathLike) -> dict[str, str]:
    return dict(_load_metadata(Path(path)).get('custom_data') or {})
