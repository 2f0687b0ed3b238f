"""Repair a bag that was not closed, as ``ros2 bag reindex`` does (:func:`reindex`)."""

import os

from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer
from vcs_ibvs import atomic
from vcs_ibvs.io.bag.mcap_file import _Broken, _ChunkEnd, _data_records, _mcap_files, _McapFile
from vcs_ibvs.io.bag.metadata import _bag_metadata, _seconds, dump_yaml, METADATA_FILE, \
    read_metadata
from vcs_ibvs.io.bag.qos import channel_qos
from vcs_ibvs.io.bag.reader import BagReader
from vcs_ibvs.io.bag.writer import DEFAULT_CHUNK_SIZE


def _rewrite(store, serialized_metadata):
    """
    Write the intact records of ``store`` into a complete MCAP file that replaces it.

    The copy (chunk boundaries kept, summary and indexes added) is written to
    ``<file>.reindex``, synced, then renamed over the original: interrupted at any point,
    the original file or its complete replacement is there.
    """
    compression = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4}.get(
        store.compression, CompressionType.NONE)
    tmp = store.path + '.reindex'
    try:
        with open(store.path, 'rb') as source, open(tmp, 'wb') as out:
            writer = Writer(out, chunk_size=DEFAULT_CHUNK_SIZE, compression=compression)
            writer.start(profile=store.profile, library=store.library)
            schemas, channels = {0: 0}, {}
            try:
                for _, record in _data_records(source, store.size):
                    if isinstance(record, Schema) and record.id not in schemas:
                        schemas[record.id] = writer.register_schema(
                            record.name, record.encoding, record.data)
                    elif isinstance(record, Channel) and record.id not in channels:
                        channels[record.id] = writer.register_channel(
                            record.topic, record.message_encoding,
                            schemas.get(record.schema_id, 0), record.metadata)
                    elif isinstance(record, Message):
                        writer.add_message(channels[record.channel_id], record.log_time,
                                           record.data, record.publish_time, record.sequence)
                    elif isinstance(record, Metadata):
                        writer.add_metadata(record.name, record.metadata)
                    elif isinstance(record, Attachment):
                        writer.add_attachment(record.create_time, record.log_time,
                                              record.name, record.media_type, record.data)
                    elif isinstance(record, _ChunkEnd):
                        writer.flush()  # keep the chunks: what a later crash could lose
            except _Broken:
                pass  # the end of what the scan on opening counted
            writer.add_metadata('rosbag2', {'serialized_metadata': serialized_metadata})
            writer.finish()
            out.flush()
            os.fsync(out.fileno())
        os.replace(tmp, store.path)
        atomic.fsync_dir(os.path.dirname(os.path.abspath(store.path)))
    except BaseException:
        try:
            os.remove(tmp)
        except OSError:
            pass
        raise


def reindex(path):
    """
    Repair a bag that was not closed, as ``ros2 bag reindex`` does; return report lines.

    ``path`` is a bag folder (its metadata.yaml's files, or every ``.mcap`` in it) or one
    ``.mcap`` file. Each file without a valid summary (a killed recorder, a truncated copy) is
    rewritten with its intact messages and a summary, atomically (see :func:`_rewrite`);
    then a folder gets a new metadata.yaml built from the files, keeping ``custom_data`` and
    ``ros_distro`` of the old metadata or of the file's rosbag2 record. Raise ValueError or
    FileNotFoundError when there is nothing to repair.
    """
    path = os.fspath(path)
    if os.path.isfile(path):
        folder, files, previous = None, [path], None
    elif os.path.isdir(path):
        folder, previous = path, None
        try:
            previous = read_metadata(os.path.join(path, METADATA_FILE))
            files = [BagReader._bag_file(os.path.join(path, METADATA_FILE), p)
                     for p in previous['relative_file_paths']]
        except ValueError:  # missing or broken: rebuilt from the files, as rosbag2 does
            previous, files = None, _mcap_files(path)
        if not files:
            raise ValueError(f'{path}: no .mcap file to reindex')
    else:
        raise FileNotFoundError(f'no rosbag2 bag folder or MCAP file at {path}')
    stores = [_McapFile(p) for p in files]
    embedded = next((s.embedded for s in reversed(stores) if s.embedded), None) or {}
    source = previous or embedded
    custom = source.get('custom_data') if isinstance(source.get('custom_data'), dict) else None
    distro = source.get('ros_distro') if isinstance(source.get('ros_distro'), str) else ''
    topics = {}
    for store in stores:
        for channel_id, channel in store.channels.items():
            schema = store.schemas.get(channel.schema_id)
            topic = topics.setdefault(channel.topic, {
                'name': channel.topic, 'type': schema.name if schema else '',
                'format': channel.message_encoding, 'qos': channel_qos(channel),
                'hash': channel.metadata.get('topic_type_hash', ''), 'count': 0})
            topic['count'] += store.statistics.channel_message_counts.get(channel_id, 0)
    entries = [(os.path.basename(s.path),
                s.statistics.message_start_time if s.statistics.message_count else None,
                s.statistics.message_end_time, s.statistics.message_count) for s in stores]
    metadata = _bag_metadata(list(topics.values()), entries, custom,
                             distro or os.environ.get('ROS_DISTRO') or 'jazzy')
    report = []
    for store in stores:
        if store.intact:
            report.append(f'{store.path}: complete ({store.statistics.message_count} '
                          'messages), kept as it is')
            continue
        _rewrite(store, dump_yaml(metadata))
        report.append(f'{store.path}: rewritten with its {store.statistics.message_count} '
                      f'intact messages and a summary ({store.stop[0]} of {store.size} bytes '
                      f'were readable: {store.stop[1]})')
    if folder is not None:
        atomic.write_text(os.path.join(folder, METADATA_FILE),
                          dump_yaml({'rosbag2_bagfile_information': metadata}))
        report.append(f'{os.path.join(folder, METADATA_FILE)}: written '
                      f'({metadata["message_count"]} messages, {len(topics)} topics, '
                      f'{_seconds(metadata["duration"]["nanoseconds"])} s)')
    else:
        report.append(f'{path}: no {METADATA_FILE} written for a single file; reindex its '
                      'bag folder to get one')
    return report
