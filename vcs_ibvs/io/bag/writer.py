"""Write a rosbag2 MCAP bag the way Jazzy's rosbag2 does (:class:`BagWriter`)."""

import os
import threading
import time

from mcap.writer import CompressionType, Writer
from vcs_ibvs import atomic
from vcs_ibvs.io.bag.cdr import serialize
from vcs_ibvs.io.bag.definitions import _type_of, message_definition, normalize_type, \
    type_description_hash
from vcs_ibvs.io.bag.metadata import _bag_metadata, _LIBRARY, dump_yaml, METADATA_FILE, PROFILE, \
    SERIALIZATION_FORMAT
from vcs_ibvs.io.bag.qos import default_qos, qos_profile

# mcap's C++ McapWriterOptions default, which rosbag2's MCAP plugin keeps.
DEFAULT_CHUNK_SIZE = 768 * 1024


def _timestamp(value, name):
    try:
        stamp = value.__index__()
    except (AttributeError, TypeError):
        raise TypeError(f'{name} must be an integer number of nanoseconds, got {value!r}') \
            from None
    if not 0 <= stamp < 2 ** 63:
        raise ValueError(f'{name} must be in [0, 2**63) ns, got {stamp}')
    return stamp


class BagWriter:
    """
    Write a rosbag2 bag folder with MCAP storage, as ``ros2 bag record`` in Jazzy does.

    ``BagWriter('run1')`` creates ``run1/run1_0.mcap``; :meth:`close` finishes the MCAP file
    (chunks, indexes, summary) and writes ``run1/metadata.yaml``. Always close it: use
    ``with`` or call :meth:`close` from a shutdown or SIGINT handler (it is idempotent and,
    if it interrupts a :meth:`write`, takes effect as soon as that write has finished).
    ``compression`` is the MCAP chunk compression (``'zstd'``, ``'lz4'`` or ``'none'``);
    metadata.yaml's ``compression_*`` stay empty because they describe rosbag2's own file
    compression. The folder must not exist yet.

    What a crash (``kill -9``, power loss aside) loses is the chunk in memory: a chunk goes
    to the file once it holds ``chunk_size`` bytes or, with ``chunk_interval`` (seconds),
    once its first message is that old (checked on each write and by :meth:`flush_if_due`,
    which a recorder calls from a timer). :class:`BagReader` reads such a bag up to its last
    complete chunk and :func:`reindex` repairs it.
    """

    def __init__(self, path, compression='zstd', chunk_size=DEFAULT_CHUNK_SIZE,
                 custom_data=None, ros_distro=None, chunk_interval=None):
        compressions = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                        'none': CompressionType.NONE, '': CompressionType.NONE,
                        None: CompressionType.NONE}
        key = compression.lower() if isinstance(compression, str) else compression
        if key not in compressions:
            raise ValueError(f'compression must be zstd, lz4 or none, got {compression!r}')
        if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size <= 0:
            raise ValueError(f'chunk_size must be a positive int, got {chunk_size!r}')
        if chunk_interval is not None and not (isinstance(chunk_interval, (int, float))
                                               and 0 < chunk_interval < float('inf')):
            raise ValueError(f'chunk_interval must be a positive number of seconds or None, '
                             f'got {chunk_interval!r}')
        self.chunk_interval = chunk_interval
        self._chunk_opened = None  # monotonic time of the oldest message not on disk yet
        custom_data = dict(custom_data or {})
        if not all(isinstance(k, str) and isinstance(v, str) for k, v in custom_data.items()):
            raise ValueError('custom_data must map strings to strings')
        self.path = os.path.abspath(os.fspath(path))
        if os.path.exists(self.path):
            raise FileExistsError(f'bag folder {self.path} already exists; rosbag2 does not '
                                  'overwrite bags')
        self.file_name = f'{os.path.basename(self.path)}_0.mcap'
        self.mcap_path = os.path.join(self.path, self.file_name)
        self._custom_data = custom_data
        self._ros_distro = ros_distro or os.environ.get('ROS_DISTRO') or 'jazzy'
        self._topics = {}   # name -> dict(type, qos, hash, channel, count)
        self._schemas = {}  # type -> schema id
        self._count = 0
        self._first = self._last = None
        self._lock = threading.RLock()
        self._busy = 0
        self._close_pending = False
        self._closed = False
        os.makedirs(self.path)
        self._stream = open(self.mcap_path, 'wb')
        try:
            self._writer = Writer(self._stream, chunk_size=chunk_size,
                                  compression=compressions[key])
            self._writer.start(profile=PROFILE, library=_LIBRARY)
            # rosbag2 stores its metadata in the MCAP file on open and again on close.
            self._writer.add_metadata('rosbag2', {'serialized_metadata': dump_yaml(
                self._metadata())})
            self._stream.flush()  # a header on disk: a crash leaves a readable (empty) bag
        except BaseException:
            self._closed = True
            self._stream.close()
            raise

    # context manager -------------------------------------------------------------------
    def __enter__(self):
        """Return the writer itself."""
        return self

    def __exit__(self, *exc_info):
        """Close the bag, also when the block raised."""
        self.close()

    # state -----------------------------------------------------------------------------
    @property
    def closed(self):
        """Return whether :meth:`close` has run (or is pending behind an interrupted write)."""
        return self._closed or self._close_pending

    @property
    def message_count(self):
        """Return the number of messages written so far."""
        return self._count

    def topics(self):
        """Return ``{topic: msg_type}`` of the topics added so far."""
        return {name: t['type'] for name, t in self._topics.items()}

    def _check_open(self):
        if self.closed:
            raise ValueError(f'bag {self.path} is closed')

    # writing ---------------------------------------------------------------------------
    def add_topic(self, name, msg_type, qos=None):
        """
        Add a topic of ``msg_type`` (``'pkg/msg/Type'``) before writing to it.

        ``qos`` is the offered QoS profile to record: None (reliable, volatile, keep_last
        10, so both reliable and best-effort subscribers receive the playback), an rclpy
        ``QoSProfile``, a mapping (see :func:`qos_profile`) or a list of those (one per
        publisher; ``[]`` lets ``ros2 bag play`` choose). Adding a topic again with the same
        type does nothing; with another type it raises ValueError, as does an unknown type.
        """
        with self._lock:
            self._check_open()
            if not isinstance(name, str) or not name:
                raise ValueError(f'topic name must be a non-empty string, got {name!r}')
            msg_type = normalize_type(msg_type)
            if name in self._topics:
                if self._topics[name]['type'] != msg_type:
                    raise ValueError(f'topic {name!r} already has type '
                                     f'{self._topics[name]["type"]}, not {msg_type}')
                return
            encoding, text = message_definition(msg_type)
            if qos is None:
                profiles = [default_qos()]
            elif isinstance(qos, (list, tuple)):
                profiles = [qos_profile(q) for q in qos]
            else:
                profiles = [qos_profile(qos)]
            type_hash = type_description_hash(msg_type)
            if msg_type not in self._schemas:
                self._schemas[msg_type] = self._writer.register_schema(
                    msg_type, encoding, text.encode('utf-8'))
            channel = self._writer.register_channel(
                name, SERIALIZATION_FORMAT, self._schemas[msg_type],
                {'offered_qos_profiles': dump_yaml(profiles), 'topic_type_hash': type_hash})
            self._topics[name] = {'type': msg_type, 'qos': profiles, 'hash': type_hash,
                                  'channel': channel, 'count': 0}

    def write(self, topic, msg, log_time_ns, publish_time_ns=None):
        """
        Write one message: an rclpy message object or its CDR bytes.

        ``log_time_ns`` is the receive time (MCAP log time, what ``ros2 bag play`` replays
        by), ``publish_time_ns`` the send time (default: the log time). A message object on
        a topic not added yet adds it with the default QoS; bytes need :meth:`add_topic`.
        """
        with self._lock:
            self._check_open()
            info = self._topics.get(topic)
            if isinstance(msg, (bytes, bytearray, memoryview)):
                if info is None:
                    raise ValueError(f'topic {topic!r} was not added; call add_topic() first')
                data = bytes(msg)
                if len(data) < 4 or data[0] != 0 or data[1] not in (0, 1):
                    raise ValueError(f'bytes for {topic!r} do not start with a CDR '
                                     'encapsulation header (00 01 00 00)')
            else:
                msg_type = _type_of(msg)
                if msg_type is None:
                    raise TypeError(f'msg must be an rclpy message or CDR bytes, got '
                                    f'{type(msg).__name__}')
                if info is None:
                    self.add_topic(topic, msg_type)
                    info = self._topics[topic]
                elif info['type'] != msg_type:
                    raise ValueError(f'topic {topic!r} has type {info["type"]}, got a '
                                     f'{msg_type} message')
                data = serialize(msg)
            log_time = _timestamp(log_time_ns, 'log_time_ns')
            publish_time = (log_time if publish_time_ns is None
                            else _timestamp(publish_time_ns, 'publish_time_ns'))
            self._busy += 1
            try:
                written = self._stream.tell()
                self._writer.add_message(info['channel'], log_time, data, publish_time, 0)
                info['count'] += 1
                self._count += 1
                self._first = log_time if self._first is None else min(self._first, log_time)
                self._last = log_time if self._last is None else max(self._last, log_time)
                if self._stream.tell() != written:  # the chunk reached chunk_size
                    self._stream.flush()  # whole, not torn in the file object's buffer
                    self._chunk_opened = None
                elif self._chunk_opened is None:
                    self._chunk_opened = time.monotonic()
                self._flush_if_due()
            finally:
                self._busy -= 1
                if self._close_pending and not self._busy:
                    self._close_pending = False
                    self._finish()

    def flush(self):
        """Write the chunk in progress to the file (readable by BagReader, if not closed)."""
        with self._lock:
            self._check_open()
            self._writer.flush()
            self._chunk_opened = None

    def flush_if_due(self):
        """Write the chunk in progress if ``chunk_interval`` has passed; return whether."""
        with self._lock:
            return not self.closed and not self._busy and self._flush_if_due()

    def _flush_if_due(self):
        if (self.chunk_interval is None or self._chunk_opened is None
                or time.monotonic() - self._chunk_opened < self.chunk_interval):
            return False
        self._writer.flush()
        self._chunk_opened = None
        return True

    def close(self):
        """Finish the MCAP file and write metadata.yaml; later calls do nothing."""
        with self._lock:
            if self.closed:
                return
            if self._busy:  # called from a signal handler in the middle of write()
                self._close_pending = True
                return
            self._finish()

    def _finish(self):
        self._closed = True
        try:
            metadata = self._metadata()
            self._writer.add_metadata('rosbag2', {'serialized_metadata': dump_yaml(metadata)})
            self._writer.finish()
            self._stream.flush()
            os.fsync(self._stream.fileno())
        finally:
            self._stream.close()
        atomic.write_text(os.path.join(self.path, METADATA_FILE),
                          dump_yaml({'rosbag2_bagfile_information': metadata}))

    def _metadata(self):
        topics = [dict(t, name=name) for name, t in self._topics.items()]
        return _bag_metadata(topics, [(self.file_name, self._first, self._last, self._count)],
                             self._custom_data, self._ros_distro)
