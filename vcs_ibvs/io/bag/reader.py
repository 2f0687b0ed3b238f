"""Read a rosbag2 MCAP bag (:class:`BagReader`) and summarise it as ``ros2 bag info`` does."""

import heapq
import os
import time

from vcs_ibvs.io.bag.definitions import message_class
from vcs_ibvs.io.bag.mcap_file import _mcap_files, _McapFile
from vcs_ibvs.io.bag.metadata import _seconds, METADATA_FILE, read_metadata, \
    SERIALIZATION_FORMAT, STORAGE_IDENTIFIER
from vcs_ibvs.io.bag.qos import channel_qos


class BagReader:
    """
    Read a rosbag2 MCAP bag: a bag folder with metadata.yaml, or a bare ``.mcap`` file.

    Opening validates metadata.yaml (every key Jazzy's reader needs) and the MCAP files'
    headers and summaries; problems raise ValueError naming the file. Message data is read
    lazily by :meth:`messages`. ``message_count``, ``start_ns`` and ``duration_ns`` come from
    metadata.yaml when there is one, as in ``ros2 bag info``, else from the MCAP statistics.

    A bag that was not closed (a killed recorder: no metadata.yaml, no MCAP summary) or a
    truncated file is read as far as it is intact: every complete chunk up to the first
    broken record. :attr:`warnings` then says how many messages were recovered, where the
    reading stopped and how to repair the bag (:func:`reindex`); the counts and times are
    those of the recovered messages.
    """

    def __init__(self, path):
        self.path = os.fspath(path)
        self.warnings = []
        metadata_path = os.path.join(self.path, METADATA_FILE)
        if os.path.isdir(self.path) and os.path.isfile(metadata_path):
            self.metadata = read_metadata(metadata_path)
            storage = self.metadata['storage_identifier']
            if storage != STORAGE_IDENTIFIER:
                raise ValueError(f'{metadata_path}: storage_identifier {storage!r} is not '
                                 f'supported, only {STORAGE_IDENTIFIER!r}')
            mode = self.metadata.get('compression_mode', '')
            if mode not in ('', 'none', 'None', 'NONE'):
                raise ValueError(f'{metadata_path}: rosbag2 {mode} compression '
                                 f'({self.metadata.get("compression_format")}) is not supported')
            self.files = [self._bag_file(metadata_path, p)
                          for p in self.metadata['relative_file_paths']]
            if not self.files:
                raise ValueError(f'{metadata_path}: relative_file_paths lists no MCAP file')
        elif os.path.isdir(self.path):
            self.metadata = None
            self.files = _mcap_files(self.path)
            if not self.files:
                raise ValueError(f'{self.path}: not a rosbag2 bag folder: {METADATA_FILE} is '
                                 'missing and it holds no .mcap file')
            self.warnings.append(f'{self.path}: the bag was not closed ({METADATA_FILE} is '
                                 'missing): its MCAP files are read as far as they are intact')
        elif os.path.isfile(self.path):
            self.metadata = None
            self.files = [self.path]
        else:
            raise FileNotFoundError(f'no rosbag2 bag folder or MCAP file at {self.path}')
        self._stores = [_McapFile(p) for p in self.files]
        damaged = [s.damage() for s in self._stores if not s.intact]
        self.warnings += damaged
        if self.warnings:
            self.warnings.append(f'repair it with: bag_reindex {self.path}')
        # a truncated file makes metadata.yaml's counts and times wrong: count what is there
        self._summary = self.metadata if self.metadata is not None and not damaged else None
        self._types, self._counts = {}, {}
        if self.metadata is not None:
            for topic in self.metadata['topics_with_message_count']:
                name = topic['topic_metadata']['name']
                self._types[name] = topic['topic_metadata']['type']
                if self._summary is not None:
                    self._counts[name] = topic['message_count']
        for store in self._stores:
            for channel_id, channel in store.channels.items():
                if channel.topic not in self._types:
                    schema = store.schemas.get(channel.schema_id)
                    self._types[channel.topic] = schema.name if schema else ''
                if self._summary is None:
                    self._counts[channel.topic] = (
                        self._counts.get(channel.topic, 0)
                        + store.statistics.channel_message_counts.get(channel_id, 0))
        for name in self._types:
            self._counts.setdefault(name, 0)

    @property
    def intact(self):
        """Return whether the bag was closed and every file is readable to its end."""
        return not self.warnings

    @staticmethod
    def _bag_file(metadata_path, relative):
        folder = os.path.dirname(metadata_path)
        for candidate in (os.path.join(folder, relative),
                          os.path.join(folder, os.path.basename(relative))):
            if os.path.isfile(candidate):
                return candidate
        raise ValueError(f'{metadata_path}: bag file {relative!r} (relative_file_paths) is '
                         f'missing from {folder}')

    def __enter__(self):
        """Return the reader itself (it holds no open file between calls)."""
        return self

    def __exit__(self, *exc_info):
        """Do nothing: every :meth:`messages` call opens and closes its own files."""

    # summary ---------------------------------------------------------------------------
    def topics(self):
        """Return ``{topic: msg_type}``, in metadata order."""
        return dict(self._types)

    def offered_qos(self):
        """Return ``{topic: [offered QoS profile]}`` as recorded (MCAP channel metadata)."""
        offers = {}
        for store in self._stores:
            for channel in store.channels.values():
                if not offers.get(channel.topic):
                    offers[channel.topic] = channel_qos(channel)
        return {topic: offers.get(topic, []) for topic in self._types}

    def topic_counts(self):
        """Return ``{topic: message count}``."""
        return dict(self._counts)

    @property
    def message_count(self):
        """Return the number of messages in the bag."""
        if self._summary is not None:
            return self._summary['message_count']
        return sum(s.statistics.message_count for s in self._stores)

    @property
    def start_ns(self):
        """Return the log time of the first message (rosbag2's starting_time), in ns."""
        if self._summary is not None:
            return self._summary['starting_time']['nanoseconds_since_epoch']
        return min((s.statistics.message_start_time for s in self._stores
                    if s.statistics.message_count), default=0)

    @property
    def duration_ns(self):
        """Return the last minus the first log time, in ns."""
        if self._summary is not None:
            return self._summary['duration']['nanoseconds']
        ends = [s.statistics.message_end_time for s in self._stores if s.statistics.message_count]
        return max(ends) - self.start_ns if ends else 0

    @property
    def end_ns(self):
        """Return the log time of the last message, in ns."""
        return self.start_ns + self.duration_ns

    @property
    def ros_distro(self):
        """Return the ROS distribution that wrote the bag, or '' when it is not recorded."""
        source = self.metadata or next((s.embedded for s in self._stores if s.embedded), {})
        distro = source.get('ros_distro', '')
        return distro if isinstance(distro, str) else ''

    @property
    def size(self):
        """Return the bytes on disk: the bag folder's files, or the bare file."""
        if not os.path.isdir(self.path):
            return os.path.getsize(self.path)
        return sum(e.stat().st_size for e in os.scandir(self.path) if e.is_file())

    # messages --------------------------------------------------------------------------
    def messages(self, topics=None, publish_time=False):
        """
        Yield ``(topic, msg_type, log_time_ns, cdr_bytes)`` in log-time order.

        ``topics`` (a name or a list) restricts the output; names not in the bag are
        ignored, as rosbag2's topic filter does. ``publish_time``: each tuple ends with the
        message's MCAP publish time too (ns; the sender's time where the recorder had it).
        Corrupt data raises ValueError.
        """
        wanted = [topics] if isinstance(topics, str) else (
            None if topics is None else list(topics))
        streams = [store.messages(wanted, self._types) for store in self._stores]
        merged = streams[0] if len(streams) == 1 else heapq.merge(
            *streams, key=lambda item: item[2])
        yield from (merged if publish_time else (item[:4] for item in merged))

    @staticmethod
    def deserialize(msg_type, cdr_bytes):
        """Return the rclpy message of type ``msg_type`` decoded from CDR bytes."""
        cls = message_class(msg_type)
        from rclpy.serialization import deserialize_message
        try:
            return deserialize_message(bytes(cdr_bytes), cls)
        except Exception as exc:  # rclpy raises RMWError (a RuntimeError) and others
            raise ValueError(f'cannot deserialize {len(cdr_bytes)} bytes as {msg_type}: '
                             f'{exc}') from exc

    def read_messages(self, topics=None):
        """Yield ``(topic, log_time_ns, message)`` with rclpy message objects."""
        for topic, msg_type, log_time, data in self.messages(topics):
            yield topic, log_time, self.deserialize(msg_type, data)

    # ros2 bag info ---------------------------------------------------------------------
    def info(self):
        """Return a summary laid out like ``ros2 bag info`` in Jazzy."""
        pad = ' ' * 19
        files = (list(self.metadata['relative_file_paths']) if self.metadata is not None
                 else [os.path.basename(p) for p in self.files] if os.path.isdir(self.path)
                 else [self.path])
        topics, services = [], []
        for name, msg_type in self._types.items():
            count = self._counts.get(name, 0)
            if _is_service_event(name, msg_type):
                services.append(f'Service: {name[:-len("/_service_event")]} | Type: '
                                f'{msg_type[:-len("_Event")]} | Event Count: {count} | '
                                f'Serialization Format: {SERIALIZATION_FORMAT}')
            else:
                topics.append(f'Topic: {name} | Type: {msg_type} | Count: {count} | '
                              f'Serialization Format: {SERIALIZATION_FORMAT}')
        service_events = sum(self._counts.get(n, 0) for n, t in self._types.items()
                             if _is_service_event(n, t))
        lines = ['',
                 'Files:             ' + f'\n{pad}'.join(files),
                 f'Bag size:          {_format_size(self.size)}',
                 f'Storage id:        {STORAGE_IDENTIFIER}',
                 f'ROS Distro:        {self.ros_distro or "unknown"}',
                 f'Duration:          {_seconds(self.duration_ns)}s',
                 f'Start:             {_format_time(self.start_ns)}',
                 f'End:               {_format_time(self.end_ns)}',
                 f'Messages:          {self.message_count - service_events}',
                 'Topic information: ' + f'\n{pad}'.join(topics),
                 f'Service:           {len(services)}',
                 'Service information: ' + f'\n{pad}  '.join(services)]
        if self.warnings:  # what a bag that was not closed (or was cut) still holds
            lines.append('Warnings:          ' + f'\n{pad}'.join(self.warnings))
        return '\n'.join(lines) + '\n'


def _is_service_event(name, msg_type):
    return (len(name) > len('/_service_event') and name.endswith('/_service_event')
            and len(msg_type) > len('_Event') and '/srv/' in msg_type
            and msg_type.endswith('_Event'))


def _format_time(nanoseconds):
    try:
        local = time.localtime(nanoseconds // 1_000_000_000)
        stamp = (time.strftime('%b %e %Y %H:%M:%S', local)
                 + f'.{nanoseconds % 1_000_000_000:09d}')
    except (OverflowError, OSError, ValueError):
        stamp = '(out of range)'
    return f'{stamp} ({_seconds(nanoseconds)})'


def _format_size(size):
    value, units = float(size), ('B', 'KiB', 'MiB', 'GiB', 'TiB')
    index = 0
    while value >= 1024 and index < 4:
        value /= 1024
        index += 1
    return f'{value:.0f} {units[0]}' if index == 0 else f'{value:.1f} {units[index]}'


def info(path):
    """Return a ``ros2 bag info``-style summary of a bag folder or a bare ``.mcap`` file."""
    return BagReader(path).info()
