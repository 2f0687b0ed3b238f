"""Read an MCAP file record by record, to the first damaged one (a killed recorder's file)."""

from io import BytesIO
import os
import re
import struct

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Chunk, Header, Message, Metadata, Schema, Statistics
from mcap.stream_reader import breakup_chunk, MAGIC_SIZE
from mcap.writer import MCAP0_MAGIC
from vcs_ibvs.io.bag.metadata import _seconds
import yaml

try:  # the zstd decoder's own error type, when mcap uses the zstandard module
    from zstandard import ZstdError
except ImportError:  # pragma: no cover - mcap then cannot write zstd chunks either
    ZstdError = McapError

# What a damaged MCAP file makes the mcap library (and its decompressors) raise.
_MCAP_ERRORS = (McapError, ZstdError, struct.error, EOFError, ValueError, KeyError, IndexError,
                TypeError, OverflowError, RuntimeError, MemoryError)


class _Broken(Exception):
    """The first record of an MCAP file that is incomplete or corrupt, and its byte offset."""

    def __init__(self, offset, reason):
        super().__init__(f'byte {offset}: {reason}')
        self.offset, self.reason = offset, reason


class _ChunkEnd:
    """Marks, in :func:`_data_records`, the end of one chunk's records."""

    def __init__(self, compression):
        self.compression = compression


_RECORD_PREFIX = 9  # opcode (1 byte) and record length (8 bytes)
_RECORDS = {Opcode.SCHEMA: Schema.read, Opcode.CHANNEL: Channel.read,
            Opcode.CHUNK: Chunk.read, Opcode.METADATA: Metadata.read,
            Opcode.ATTACHMENT: Attachment.read}


def _opcode_name(opcode):
    try:
        return Opcode(opcode).name.title().replace('_', '')
    except ValueError:
        return f'unknown (opcode {opcode:#04x})'


def _read_header(f, size):
    """Read the magic and the Header record; return (Header, offset after it)."""
    magic = f.read(MAGIC_SIZE)
    if magic != MCAP0_MAGIC:
        raise McapError(f'invalid magic {magic[:8]!r}')
    prefix = f.read(_RECORD_PREFIX)
    if len(prefix) < _RECORD_PREFIX or prefix[0] != Opcode.HEADER:
        raise McapError('no Header record after the magic')
    length = struct.unpack('<Q', prefix[1:])[0]
    if MAGIC_SIZE + _RECORD_PREFIX + length > size:
        raise McapError('incomplete Header record')
    header = Header.read(ReadDataStream(BytesIO(f.read(length))))
    return header, MAGIC_SIZE + _RECORD_PREFIX + length


def _data_records(f, size):
    """
    Yield ``(offset, record)`` of an MCAP file's data section in file order, up to ``size``.

    A chunk's schemas, channels and messages are yielded one by one once the whole chunk
    decompressed and passed its CRC (so a chunk counts completely or not at all), followed by
    a :class:`_ChunkEnd`. Return at the DataEnd record; raise :class:`_Broken` at the first
    record that is incomplete or corrupt, or at the end of a file that has no DataEnd (a
    recording that was not closed).
    """
    f.seek(0)
    _, offset = _read_header(f, size)
    channels = set()
    while True:
        if offset == size:
            raise _Broken(offset, 'the file ends without a summary (the recording was not '
                                  'closed)')
        prefix = f.read(_RECORD_PREFIX)
        if len(prefix) < _RECORD_PREFIX or offset + _RECORD_PREFIX > size:
            raise _Broken(offset, f'incomplete record ({size - offset} bytes left)')
        opcode, length = prefix[0], struct.unpack('<Q', prefix[1:])[0]
        name = _opcode_name(opcode)
        if length > size - offset - _RECORD_PREFIX:
            raise _Broken(offset, f'incomplete {name} record ({length} bytes announced, '
                                  f'{size - offset - _RECORD_PREFIX} present)')
        if opcode == Opcode.DATA_END:
            return
        body = f.read(length)
        try:
            if opcode == Opcode.MESSAGE:
                records = [Message.read(ReadDataStream(BytesIO(body)), length)]
            elif opcode in _RECORDS:
                records = [_RECORDS[opcode](ReadDataStream(BytesIO(body)))]
            else:  # message indexes, unknown records: nothing a reader needs
                records = []
            if records and isinstance(records[0], Chunk):
                chunk = records[0]
                records = breakup_chunk(chunk, validate_crc=True) + [
                    _ChunkEnd(chunk.compression)]
        except _MCAP_ERRORS as exc:
            raise _Broken(offset, f'corrupt {name} record: {type(exc).__name__}: {exc}') \
                from None
        for record in records:  # a message needs its channel, written before it
            if isinstance(record, Channel):
                channels.add(record.id)
            elif isinstance(record, Message) and record.channel_id not in channels:
                raise _Broken(offset, f'{name} record with a message on unknown channel '
                                      f'{record.channel_id}')
        for record in records:
            yield offset, record
        offset += _RECORD_PREFIX + length


class _McapFile:
    """
    Summary of one MCAP file of a bag, and message iteration over it.

    A file with a summary is read through its indexes. One without (a recording that was
    killed, a truncated copy) is read sequentially up to its first broken record:
    ``stop`` then holds ``(byte offset, reason)`` and only the complete records before it
    count, chunk by chunk.
    """

    def __init__(self, path):
        self.path = path
        self.embedded = None  # the last 'rosbag2' metadata record's YAML, parsed
        self.stop = None
        self.summary_error = None  # why the summary could not be read, if the data could
        self.indexed = False
        self.compression = 'zstd'
        try:
            with open(path, 'rb') as f:
                self.size = os.fstat(f.fileno()).st_size
                try:
                    reader = make_reader(f)
                    header = reader.get_header()
                    summary = reader.get_summary()
                except _MCAP_ERRORS as exc:  # no footer: a recording that did not close
                    summary, self.summary_error = None, f'{type(exc).__name__}: {exc}'
                if summary is not None and summary.statistics is not None:
                    self.indexed = True
                    self.schemas = dict(summary.schemas)
                    self.channels = dict(summary.channels)
                    self.statistics = summary.statistics
                    records = list(reader.iter_metadata()) if summary.metadata_indexes else []
                    self.ordered = True
                else:  # no summary (or no statistics): scan the file
                    f.seek(0)
                    header, _ = _read_header(f, self.size)
                    records = self._scan(f)
        except OSError as exc:
            raise ValueError(f'{path}: cannot read MCAP file: {exc.strerror or exc}') from None
        except _MCAP_ERRORS as exc:
            raise ValueError(f'{path}: not a valid MCAP file (truncated or corrupt): '
                             f'{type(exc).__name__}: {exc}') from exc
        self.profile, self.library = header.profile, header.library
        for record in records:
            if isinstance(record, Metadata) and record.name == 'rosbag2':
                try:
                    parsed = yaml.safe_load(record.metadata.get('serialized_metadata', ''))
                except yaml.YAMLError:
                    parsed = None
                if isinstance(parsed, dict):
                    self.embedded = parsed
        for channel in self.channels.values():
            if channel.schema_id and channel.schema_id not in self.schemas:
                raise ValueError(f'{path}: channel {channel.topic!r} refers to a missing schema')

    def _scan(self, stream):
        self.schemas, self.channels, records = {}, {}, []
        counts, first, last, total, self.ordered = {}, None, None, 0, True
        compressions = []
        try:
            for _, record in _data_records(stream, self.size):
                if isinstance(record, Schema):
                    self.schemas.setdefault(record.id, record)
                elif isinstance(record, Channel):
                    self.channels.setdefault(record.id, record)
                elif isinstance(record, Message):
                    counts[record.channel_id] = counts.get(record.channel_id, 0) + 1
                    self.ordered = self.ordered and (last is None or record.log_time >= last)
                    first = record.log_time if first is None else min(first, record.log_time)
                    last = record.log_time if last is None else max(last, record.log_time)
                    total += 1
                elif isinstance(record, Metadata):
                    records.append(record)
                elif isinstance(record, _ChunkEnd):
                    compressions.append(record.compression)
        except _Broken as exc:
            self.stop = (exc.offset, exc.reason)
        if compressions:
            self.compression = compressions[0]
        self.statistics = Statistics(
            message_count=total, schema_count=len(self.schemas),
            channel_count=len(self.channels), attachment_count=0, metadata_count=len(records),
            chunk_count=len(compressions), message_start_time=first or 0,
            message_end_time=last or 0, channel_message_counts=counts)
        return records

    @property
    def intact(self):
        """Return whether the whole file was readable (a closed recording)."""
        return self.stop is None and self.summary_error is None

    def damage(self):
        """Return one line: how many messages were recovered and where reading stopped."""
        stats = self.statistics
        if self.stop is None:
            return '' if self.intact else (
                f'{self.path}: all {stats.message_count} messages are intact, but the summary '
                f'after them is damaged ({self.summary_error})')
        span = (f'{_seconds(stats.message_end_time - stats.message_start_time)} s of data'
                if stats.message_count else 'no data')
        offset, reason = self.stop
        return (f'{self.path}: recovered {stats.message_count} complete messages ({span}); '
                f'reading stopped at byte {offset} of {self.size}: {reason}')

    def messages(self, topics, types):
        if self.indexed:
            yield from self._indexed_messages(topics, types)
            return
        wanted = None if topics is None else set(topics)
        stream = self._scanned_messages(wanted, types)
        yield from (stream if self.ordered else sorted(stream, key=lambda item: item[2]))

    def _scanned_messages(self, wanted, types):
        try:
            with open(self.path, 'rb') as f:
                try:
                    for _, record in _data_records(f, self.size):
                        if not isinstance(record, Message):
                            continue
                        channel = self.channels.get(record.channel_id)
                        if channel is None or wanted is not None and channel.topic not in wanted:
                            continue
                        schema = self.schemas.get(channel.schema_id)
                        msg_type = types.get(channel.topic) or (schema.name if schema else '')
                        yield channel.topic, msg_type, record.log_time, record.data, \
                            record.publish_time
                except _Broken:  # where the scan on opening stopped, already reported
                    pass
        except OSError as exc:
            raise ValueError(f'{self.path}: cannot read MCAP file: {exc.strerror or exc}') \
                from None
        except _MCAP_ERRORS as exc:
            raise ValueError(f'{self.path}: not a valid MCAP file any more: '
                             f'{type(exc).__name__}: {exc}') from exc

    def _indexed_messages(self, topics, types):
        try:
            with open(self.path, 'rb') as f:
                reader = make_reader(f, validate_crcs=True)
                for schema, channel, message in reader.iter_messages(topics=topics):
                    msg_type = types.get(channel.topic) or (schema.name if schema else '')
                    yield channel.topic, msg_type, message.log_time, message.data, \
                        message.publish_time
        except OSError as exc:
            raise ValueError(f'{self.path}: cannot read MCAP file: {exc.strerror or exc}') \
                from None
        except _MCAP_ERRORS as exc:
            raise ValueError(f'{self.path}: corrupt MCAP data: {type(exc).__name__}: '
                             f'{exc}') from exc


def _split_index(name):
    match = re.search(r'_(\d+)\.mcap$', name)
    return (int(match[1]) if match else -1, name)


def _mcap_files(folder):
    """Return the ``.mcap`` files of a folder in rosbag2's split order (``name_0``, ``_1``…)."""
    names = [e.name for e in os.scandir(folder) if e.is_file() and e.name.endswith('.mcap')]
    return [os.path.join(folder, n) for n in sorted(names, key=_split_index)]
