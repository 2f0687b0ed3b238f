"""rosbag2 MCAP bags: written as Jazzy writes them, read back by three independent readers."""

import os
import re
import shutil
import time
import warnings

from geometry_msgs.msg import Point32, PolygonStamped, PoseStamped
from mcap.reader import make_reader
import numpy as np
import pytest
from sensor_msgs.msg import CameraInfo, CompressedImage, JointState, RegionOfInterest
from std_msgs.msg import Empty, String
from vcs_ibvs import topics
from vcs_ibvs.io.bag import (BagReader, BagWriter, cdr_length, dump_yaml, info, message_definition,
                             serialize)
import yaml

pytestmark = pytest.mark.unit

T0 = 1_700_000_000_123_456_789
FRAME_NS = 33_333_333
TOPICS = {
    topics.image('left', transport='compressed'): 'sensor_msgs/msg/CompressedImage',
    topics.camera_info('left'): 'sensor_msgs/msg/CameraInfo',
    '/marker/corners': 'geometry_msgs/msg/PolygonStamped',
    '/marker/pose': 'geometry_msgs/msg/PoseStamped',
}
PER_TOPIC = 3


def stamp_of(msg, ns):
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)
    return msg


def make_message(topic, i, ns, rng):
    """Return a distinct message for frame ``i`` of ``topic`` stamped at ``ns``."""
    if topic.endswith('compressed'):
        msg = CompressedImage(format='mono8; png compressed ')
        msg.data = rng.integers(0, 256, 7 + 13 * i, dtype=np.uint8).tobytes()
    elif topic.endswith('camera_info'):
        msg = CameraInfo(height=480, width=640 + i, distortion_model='plumb_bob',
                         binning_x=i, binning_y=1)
        msg.d = list(rng.normal(size=5))
        msg.k = list(rng.normal(size=9))
        msg.r = list(np.eye(3).ravel())
        msg.p = list(rng.normal(size=12))
        msg.roi = RegionOfInterest(x_offset=i, y_offset=2 * i, height=10, width=20,
                                   do_rectify=bool(i % 2))
    elif topic.endswith('corners'):
        msg = PolygonStamped()
        msg.polygon.points = [Point32(x=0.5 * k + i, y=-0.25 * k, z=2.0) for k in range(4)]
    else:
        msg = PoseStamped()
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = rng.normal(size=3)
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        (msg.pose.orientation.x, msg.pose.orientation.y, msg.pose.orientation.z,
         msg.pose.orientation.w) = q
    msg.header.frame_id = f'left_camera_optical_frame_{i}'
    return stamp_of(msg, ns)


@pytest.fixture
def recorded(tmp_path):
    """Write a bag (messages out of log-time order across topics) and return its contents."""
    rng = np.random.default_rng(7)
    expected = []
    for k, topic in enumerate(TOPICS):
        for i in range(PER_TOPIC):
            ns = T0 + i * FRAME_NS + k * 1_000_000
            expected.append((topic, TOPICS[topic], ns, make_message(topic, i, ns, rng)))
    order = rng.permutation(len(expected))
    path = tmp_path / 'stereo_run'
    with BagWriter(path, custom_data={'experiment': 'test'}) as writer:
        writer.add_topic(topics.camera_info('left'), TOPICS[topics.camera_info('left')],
                         qos={'durability': 'transient_local', 'depth': 1})
        for j in order:
            topic, _, ns, msg = expected[j]
            writer.write(topic, msg, ns, publish_time_ns=ns - 1000)
    expected.sort(key=lambda item: item[2])
    return path, expected


def mcap_file(path):
    return path / f'{path.name}_0.mcap'


def test_bag_folder_layout(recorded):
    path, _ = recorded
    assert sorted(os.listdir(path)) == ['metadata.yaml', 'stereo_run_0.mcap']


def test_bag_reader_returns_every_message_in_log_time_order(recorded):
    path, expected = recorded
    reader = BagReader(path)
    assert reader.topics() == TOPICS
    assert reader.topic_counts() == {t: PER_TOPIC for t in TOPICS}
    assert reader.message_count == len(expected)
    assert reader.start_ns == expected[0][2]
    assert reader.duration_ns == expected[-1][2] - expected[0][2]
    assert reader.ros_distro == 'jazzy'
    got = list(reader.messages())
    assert [(t, ty, ns) for t, ty, ns, _ in got] == [(t, ty, ns) for t, ty, ns, _ in expected]
    for (_, msg_type, _, data), (_, _, _, original) in zip(got, expected):
        assert isinstance(data, bytes) and data[:4] == b'\x00\x01\x00\x00'
        decoded = reader.deserialize(msg_type, data)
        assert type(decoded) is type(original)
        assert decoded == original
    only = list(reader.messages(topics='/marker/pose'))
    assert [m[2] for m in only] == [ns for t, _, ns, _ in expected if t == '/marker/pose']
    assert list(reader.messages(topics=['/not/in/bag'])) == []
    sent = list(reader.messages(publish_time=True))  # the send times, as written
    assert [m[:4] for m in sent] == got and [m[4] for m in sent] == [m[2] - 1000 for m in got]


def test_bare_mcap_file_reads_the_same(recorded):
    path, expected = recorded
    reader = BagReader(mcap_file(path))
    assert reader.metadata is None
    assert reader.topics() == TOPICS
    assert reader.message_count == len(expected)
    assert reader.start_ns == expected[0][2]
    assert reader.duration_ns == expected[-1][2] - expected[0][2]
    assert reader.ros_distro == 'jazzy'  # from the rosbag2 metadata record in the file
    assert [m[2] for m in reader.messages()] == [e[2] for e in expected]


def test_mcap_ros2_decodes_with_the_schema_text(recorded):
    path, expected = recorded
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', DeprecationWarning)
        from mcap_ros2.reader import read_ros2_messages
    got = list(read_ros2_messages(str(mcap_file(path))))
    assert len(got) == len(expected)
    for item, (topic, msg_type, ns, original) in zip(got, expected):
        assert item.channel.topic == topic and item.schema.name == msg_type
        assert item.log_time_ns == ns and item.publish_time_ns == ns - 1000
        decoded = item.ros_msg
        assert decoded.header.frame_id == original.header.frame_id
        assert (decoded.header.stamp.sec, decoded.header.stamp.nanosec) == (
            original.header.stamp.sec, original.header.stamp.nanosec)
        if msg_type.endswith('CompressedImage'):
            assert decoded.format == original.format
            assert bytes(decoded.data) == bytes(original.data)
        elif msg_type.endswith('CameraInfo'):
            assert (decoded.width, decoded.distortion_model) == (original.width, 'plumb_bob')
            for field in ('d', 'k', 'r', 'p'):
                assert list(getattr(decoded, field)) == list(getattr(original, field))
            assert decoded.roi.y_offset == original.roi.y_offset
            assert decoded.roi.do_rectify == original.roi.do_rectify
        elif msg_type.endswith('PolygonStamped'):
            assert [(p.x, p.y, p.z) for p in decoded.polygon.points] == [
                (p.x, p.y, p.z) for p in original.polygon.points]
        else:
            assert decoded.pose.orientation.w == original.pose.orientation.w
            assert decoded.pose.position.x == original.pose.position.x


def rosbags_fields(msg, msg_type):
    """Return comparable fields of a rosbags or rclpy message."""
    stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id)
    if msg_type.endswith('CompressedImage'):
        return stamp, msg.format, bytes(bytearray(msg.data))
    if msg_type.endswith('CameraInfo'):
        return (stamp, msg.width, list(msg.d), list(msg.k), list(msg.p), msg.roi.x_offset,
                bool(msg.roi.do_rectify))
    if msg_type.endswith('PolygonStamped'):
        return stamp, [(p.x, p.y, p.z) for p in msg.polygon.points]
    o = msg.pose.orientation
    return stamp, msg.pose.position.x, (o.x, o.y, o.z, o.w)


def test_rosbags_reads_the_bag_folder(recorded):
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import get_typestore, Stores
    path, expected = recorded
    typestore = get_typestore(Stores.ROS2_JAZZY)
    with Reader(path) as reader:
        assert reader.message_count == len(expected)
        assert reader.start_time == expected[0][2]
        assert reader.ros_distro == 'jazzy'
        assert {c.topic: c.msgtype for c in reader.connections} == TOPICS
        info_qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
        assert info_qos[topics.camera_info('left')][0].depth == 1
        got = [(c.topic, ns, typestore.deserialize_cdr(raw, c.msgtype))
               for c, ns, raw in reader.messages()]
    assert [(t, ns) for t, ns, _ in got] == [(t, ns) for t, _, ns, _ in expected]
    for (_, _, decoded), (_, msg_type, _, original) in zip(got, expected):
        assert rosbags_fields(decoded, msg_type) == rosbags_fields(original, msg_type)
    # AnyReader builds its types from the bag's own ros2msg schemas and checks each against
    # the channel's RIHS01 type hash.
    with AnyReader([path]) as reader:
        decoded = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages()]
    assert [rosbags_fields(d, e[1]) for d, e in zip(decoded, expected)] == [
        rosbags_fields(e[3], e[1]) for e in expected]


@pytest.mark.parametrize('msg', [
    Empty(), String(data='héllo'), JointState(name=['a', 'b'], position=[1.0, 2.0]),
    CompressedImage(format='jpeg', data=b'abcde'), CameraInfo(d=[0.1, 0.2]),
    PolygonStamped(), PoseStamped()], ids=lambda m: type(m).__name__)
def test_serialized_length_is_exact(msg):
    from rosbags.typesys import get_typestore, Stores
    typestore = get_typestore(Stores.ROS2_JAZZY)
    msg_type = f'{type(msg).__module__.split(".")[0]}/msg/{type(msg).__name__}'
    data = serialize(msg)
    assert cdr_length(msg) == len(data)
    decoded = typestore.deserialize_cdr(data, msg_type)
    assert len(typestore.serialize_cdr(decoded, msg_type)) == len(data)
    assert BagReader.deserialize(msg_type, data) == msg


def test_metadata_yaml_is_version_9_as_jazzy_writes_it(recorded):
    path, expected = recorded
    text = (path / 'metadata.yaml').read_text()
    meta = yaml.safe_load(text)['rosbag2_bagfile_information']
    assert meta['version'] == 9
    assert meta['storage_identifier'] == 'mcap'
    assert meta['message_count'] == len(expected)
    assert meta['duration'] == {'nanoseconds': expected[-1][2] - expected[0][2]}
    assert meta['starting_time'] == {'nanoseconds_since_epoch': expected[0][2]}
    assert meta['compression_format'] == '' and meta['compression_mode'] == ''
    assert meta['relative_file_paths'] == ['stereo_run_0.mcap']
    assert meta['files'] == [{'path': 'stereo_run_0.mcap',
                              'starting_time': {'nanoseconds_since_epoch': expected[0][2]},
                              'duration': {'nanoseconds': expected[-1][2] - expected[0][2]},
                              'message_count': len(expected)}]
    assert meta['custom_data'] == {'experiment': 'test'}
    assert meta['ros_distro'] == 'jazzy'
    listed = {t['topic_metadata']['name']: t for t in meta['topics_with_message_count']}
    assert set(listed) == set(TOPICS)
    for name, topic in listed.items():
        tm = topic['topic_metadata']
        assert topic['message_count'] == PER_TOPIC
        assert (tm['type'], tm['serialization_format']) == (TOPICS[name], 'cdr')
        assert tm['type_description_hash'].startswith('RIHS01_')
        (qos,) = tm['offered_qos_profiles']
        assert qos['reliability'] == 'reliable' and qos['history'] == 'keep_last'
        assert qos['deadline'] == {'sec': 9223372036, 'nsec': 854775807}
    camera_qos = listed[topics.camera_info('left')]['topic_metadata']['offered_qos_profiles']
    assert camera_qos[0]['durability'] == 'transient_local' and camera_qos[0]['depth'] == 1
    # yaml-cpp's block layout, as in rosbag2's own fixtures
    assert '\n  topics_with_message_count:\n    - topic_metadata:\n        name: ' in text
    assert '\n  compression_format: ""\n' in text


def test_mcap_records_follow_the_ros2_profile(recorded):
    path, _ = recorded
    with open(mcap_file(path), 'rb') as f:
        reader = make_reader(f)
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        assert summary.statistics.message_count == len(TOPICS) * PER_TOPIC
        assert {c.compression for c in summary.chunk_indexes} == {'zstd'}
        schemas = {s.name: s for s in summary.schemas.values()}
        assert set(schemas) == set(TOPICS.values())
        for schema in schemas.values():
            assert schema.encoding == 'ros2msg'
            assert schema.data.decode() == message_definition(schema.name)[1]
        metadata_yaml = yaml.safe_load((path / 'metadata.yaml').read_text())
        by_name = {t['topic_metadata']['name']: t['topic_metadata']
                   for t in metadata_yaml['rosbag2_bagfile_information'][
                       'topics_with_message_count']}
        for channel in summary.channels.values():
            assert channel.message_encoding == 'cdr'
            assert yaml.safe_load(channel.metadata['offered_qos_profiles']) == \
                by_name[channel.topic]['offered_qos_profiles']
            assert channel.metadata['topic_type_hash'] == \
                by_name[channel.topic]['type_description_hash']
        records = [m for m in reader.iter_metadata() if m.name == 'rosbag2']
        final = yaml.safe_load(records[-1].metadata['serialized_metadata'])
        assert final['message_count'] == len(TOPICS) * PER_TOPIC and final['version'] == 9


def test_camera_info_schema_has_every_nested_definition():
    encoding, text = message_definition('sensor_msgs/msg/CameraInfo')
    assert encoding == 'ros2msg'
    sep = '\n' + '=' * 80 + '\n'
    for nested in ('MSG: std_msgs/Header', 'MSG: builtin_interfaces/Time',
                   'MSG: sensor_msgs/RegionOfInterest'):
        assert text.count(sep + nested + '\n') == 1
    first = text.split(sep)[0]
    assert 'float64[9]  k' in first.replace('\t', ' ') or 'float64[9] k' in first
    assert 'MSG:' not in first
    # rosbag2 order: sorted dependencies, depth first
    order = [line for line in text.splitlines() if line.startswith('MSG: ')]
    assert order == ['MSG: sensor_msgs/RegionOfInterest', 'MSG: std_msgs/Header',
                     'MSG: builtin_interfaces/Time']


def test_dump_yaml_parses_back():
    data = {'a': [], 'b': None, 'c': '', 'd': [{'x': 1, 'y': {'z': True}}], 'e': 'yes',
            'f': '12', 'g': 'a: b', 'h': '/topic/name'}
    assert yaml.safe_load(dump_yaml(data)) == data
    assert dump_yaml([]) == '[]'


def test_info_summarises_like_ros2_bag_info(recorded):
    path, expected = recorded
    text = info(path)
    assert 'Files:             stereo_run_0.mcap\n' in text
    assert 'Storage id:        mcap\n' in text and 'ROS Distro:        jazzy\n' in text
    duration = expected[-1][2] - expected[0][2]
    assert f'Duration:          0.{duration:09d}s\n' in text
    assert f'({T0 // 10**9}.{T0 % 10**9:09d})' in text
    assert f'Messages:          {len(expected)}\n' in text
    for topic, msg_type in TOPICS.items():
        assert (f'Topic: {topic} | Type: {msg_type} | Count: {PER_TOPIC} | '
                'Serialization Format: cdr') in text
    assert 'Service:           0\n' in text


def test_close_is_idempotent_and_writing_after_close_raises(tmp_path):
    writer = BagWriter(tmp_path / 'b')
    writer.write('/s', String(data='x'), 5)
    writer.close()
    writer.close()
    assert writer.closed
    with pytest.raises(ValueError, match='closed'):
        writer.write('/s', String(data='y'), 6)
    with pytest.raises(ValueError, match='closed'):
        writer.add_topic('/t', 'std_msgs/msg/String')
    reader = BagReader(tmp_path / 'b')
    assert [BagReader.deserialize(t, d).data for _, t, _, d in reader.messages()] == ['x']


def test_close_from_a_signal_handler_during_write_keeps_the_message(tmp_path):
    writer = BagWriter(tmp_path / 'b')
    writer.add_topic('/s', 'std_msgs/msg/String')
    inner = writer._writer.add_message

    def interrupted(*args, **kwargs):
        writer.close()  # what a SIGINT handler would do in the middle of write()
        return inner(*args, **kwargs)

    writer._writer.add_message = interrupted
    writer.write('/s', String(data='last'), 10)
    assert writer.closed
    assert os.path.exists(tmp_path / 'b' / 'metadata.yaml')
    assert [m[2] for m in BagReader(tmp_path / 'b').messages()] == [10]


def strings(path):
    return [BagReader.deserialize(t, d).data for _, t, _, d in BagReader(path).messages()]


def wait_past(since, seconds, timeout=5.0):
    """Wait (at most ``timeout``) until ``seconds`` have passed on the monotonic clock."""
    deadline = time.monotonic() + timeout
    while time.monotonic() - since < seconds:
        assert time.monotonic() < deadline
        time.sleep(0.005)


def test_chunks_reach_the_file_within_chunk_interval(tmp_path):
    path = tmp_path / 'b'
    writer = BagWriter(path, chunk_interval=0.05)
    writer.write('/s', String(data='a'), T0)  # the chunk opens (the first write imports rclpy)
    written = time.monotonic()
    assert strings(path) == []  # in the chunk being built (unless this machine stalled)
    wait_past(written, 0.05)
    assert writer.flush_if_due() and not writer.flush_if_due()
    assert strings(path) == ['a']  # what a crash now leaves
    writer.write('/s', String(data='b'), T0 + 1)
    written = time.monotonic()
    wait_past(written, 0.05)
    writer.write('/s', String(data='c'), T0 + 2)  # the chunk is due: written with this one
    assert strings(path) == ['a', 'b', 'c']
    writer.close()
    assert BagReader(path).intact and strings(path) == ['a', 'b', 'c']
    with pytest.raises(ValueError, match='chunk_interval must be a positive number'):
        BagWriter(tmp_path / 'c', chunk_interval=0)


def test_a_full_chunk_is_in_the_file_at_once(tmp_path):
    path = tmp_path / 'b'
    with BagWriter(path, chunk_size=1024, compression='none') as writer:
        for k in range(12):
            writer.write('/s', String(data=f'{k:03d}' + 'x' * 300), T0 + k)
            on_disk = strings(path)  # never a torn chunk, whole ones as soon as full
            assert on_disk == [f'{i:03d}' + 'x' * 300 for i in range(len(on_disk))]
            assert k + 1 - len(on_disk) < 4
        assert len(on_disk) >= 9


def test_writer_rejects_bad_input(tmp_path):
    with BagWriter(tmp_path / 'b') as writer:
        with pytest.raises(ValueError, match='no_such_msgs/msg/Nothing'):
            writer.add_topic('/x', 'no_such_msgs/msg/Nothing')
        with pytest.raises(ValueError, match='sensor_msgs/msg/NoSuchType'):
            writer.add_topic('/x', 'sensor_msgs/msg/NoSuchType')
        with pytest.raises(ValueError, match='pkg/msg/Type'):
            writer.add_topic('/x', 'not a type')
        with pytest.raises(ValueError, match='add_topic'):
            writer.write('/raw', b'\x00\x01\x00\x00', 1)
        writer.add_topic('/s', 'std_msgs/msg/String')
        with pytest.raises(ValueError, match='std_msgs/msg/String'):
            writer.write('/s', Empty(), 1)
        with pytest.raises(ValueError, match='already has type'):
            writer.add_topic('/s', 'std_msgs/msg/Empty')
        with pytest.raises(ValueError, match='CDR'):
            writer.write('/s', b'junk', 1)
        with pytest.raises(TypeError):
            writer.write('/s', String(), 1.5)
        with pytest.raises(ValueError, match='QoS reliability'):
            writer.add_topic('/q', 'std_msgs/msg/String', qos={'reliability': 'sometimes'})
    with pytest.raises(FileExistsError):
        BagWriter(tmp_path / 'b')
    with pytest.raises(ValueError, match='unknown message type'):
        BagReader.deserialize('no_such_msgs/msg/Nothing', b'\x00\x01\x00\x00')
    with pytest.raises(ValueError, match='cannot deserialize'):
        BagReader.deserialize('sensor_msgs/msg/CameraInfo', b'\x00\x01\x00\x00\xff\xff')


def test_raw_cdr_bytes_and_qos_profile_objects(tmp_path):
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    data = serialize(String(data='raw'))
    with BagWriter(tmp_path / 'b', compression='none') as writer:
        writer.add_topic('/raw', 'std_msgs/String',
                         qos=QoSProfile(depth=3, reliability=ReliabilityPolicy.BEST_EFFORT))
        writer.write('/raw', data, 42)
    reader = BagReader(tmp_path / 'b')
    assert reader.topics() == {'/raw': 'std_msgs/msg/String'}
    assert [(t, ns, d) for t, _, ns, d in reader.messages()] == [('/raw', 42, data)]
    qos = reader.metadata['topics_with_message_count'][0]['topic_metadata'][
        'offered_qos_profiles'][0]
    assert (qos['reliability'], qos['depth']) == ('best_effort', 3)


def test_empty_bag(tmp_path):
    BagWriter(tmp_path / 'empty').close()
    reader = BagReader(tmp_path / 'empty')
    assert reader.message_count == 0 and reader.topics() == {}
    assert list(reader.messages()) == []
    assert 'Messages:          0' in reader.info()


# corrupt input --------------------------------------------------------------------------


def read_everything(path):
    reader = BagReader(path)
    for _, msg_type, _, data in reader.messages():
        reader.deserialize(msg_type, data)


@pytest.fixture
def chunked(tmp_path):
    """Write 240 strings in log-time order, in chunks of about 2 KiB; return the bag path."""
    path = tmp_path / 'chunked'
    with BagWriter(path, chunk_size=2048) as writer:
        for k in range(240):
            writer.write('/s', String(data=f'message {k} ' + 'x' * (k % 50)), T0 + k * FRAME_NS)
    return path


def complete_chunk_messages(path, cut):
    """Return how many messages lie in the chunks that end before byte ``cut``."""
    with open(mcap_file(path), 'rb') as f:
        reader = make_reader(f)
        chunks = reader.get_summary().chunk_indexes
        ends = [c.message_end_time for c in chunks
                if c.chunk_start_offset + c.chunk_length <= cut]
        return sum(1 for _, _, m in reader.iter_messages() if ends and m.log_time <= max(ends))


def test_truncated_mcap_reads_the_complete_chunks(chunked):
    target = mcap_file(chunked)
    data = target.read_bytes()
    expected = complete_chunk_messages(chunked, len(data) // 2)
    target.write_bytes(data[:len(data) // 2])
    assert 100 < expected < 200  # chunks of the first half; the summary is the rest
    reader = BagReader(chunked)  # metadata.yaml says 240: the file has fewer now
    assert not reader.intact
    assert reader.message_count == expected and reader.topic_counts() == {'/s': expected}
    assert reader.duration_ns == (expected - 1) * FRAME_NS
    got = [BagReader.deserialize(t, d).data for _, t, _, d in reader.messages()]
    assert got == [f'message {k} ' + 'x' * (k % 50) for k in range(expected)]
    (line,) = [w for w in reader.warnings if 'recovered' in w]
    assert f'recovered {expected} complete messages' in line
    assert re.search(rf'reading stopped at byte \d+ of {len(data) // 2}: incomplete '
                     r'(Chunk|MessageIndex) record \(\d+ bytes announced, \d+ present\)$', line)
    assert reader.warnings[-1] == f'repair it with: bag_reindex {chunked}'
    assert 'Warnings:' in reader.info() and f'Messages:          {expected}\n' in reader.info()


@pytest.mark.slow
@pytest.mark.parametrize('fixture', ['recorded', 'chunked'])
def test_any_truncation_reads_an_intact_prefix_or_fails_clearly(fixture, request):
    path = request.getfixturevalue(fixture)
    path = path[0] if isinstance(path, tuple) else path
    data = mcap_file(path).read_bytes()
    expected = [m[2] for m in BagReader(path).messages()]
    for cut in np.linspace(0, len(data) - 1, 23).astype(int):
        mcap_file(path).write_bytes(data[:cut])
        try:
            reader = BagReader(path)
        except ValueError as exc:  # nothing past the MCAP header
            assert 'stereo_run_0.mcap: not a valid MCAP file' in str(exc) or \
                'chunked_0.mcap: not a valid MCAP file' in str(exc)
            assert cut < 200
            continue
        got = [m[2] for m in reader.messages()]
        assert got == expected[:len(got)] if fixture == 'chunked' else sorted(got) == got
        assert len(got) == reader.message_count
        assert any(f'recovered {len(got)} complete messages' in w
                   or f'all {len(got)} messages are intact' in w for w in reader.warnings)
        read_everything(path)


def test_garbage_bytes_give_a_clear_error(tmp_path):
    target = tmp_path / 'garbage.mcap'
    target.write_bytes(np.random.default_rng(1).integers(0, 256, 5000, np.uint8).tobytes())
    with pytest.raises(ValueError, match=r'garbage\.mcap: not a valid MCAP file'):
        BagReader(target)
    target.write_bytes(b'')
    with pytest.raises(ValueError, match='not a valid MCAP file'):
        BagReader(target)


def test_corrupt_chunk_gives_value_error_when_reading(recorded):
    path, _ = recorded
    target = mcap_file(path)
    data = bytearray(target.read_bytes())
    with open(target, 'rb') as f:
        chunk = make_reader(f).get_summary().chunk_indexes[0]
    middle = chunk.chunk_start_offset + chunk.chunk_length // 2
    data[middle:middle + 16] = bytes(16)
    target.write_bytes(bytes(data))
    reader = BagReader(path)
    with pytest.raises(ValueError, match=r'stereo_run_0\.mcap: corrupt MCAP data'):
        list(reader.messages())


def test_folder_without_metadata_reads_as_a_bag_not_closed(recorded, tmp_path):
    path, expected = recorded
    (path / 'metadata.yaml').unlink()
    reader = BagReader(path)
    assert reader.metadata is None and not reader.intact
    assert reader.message_count == len(expected) and reader.topics() == TOPICS
    assert [m[2] for m in reader.messages()] == [e[2] for e in expected]
    assert reader.warnings == [
        f'{path}: the bag was not closed (metadata.yaml is missing): its MCAP files are '
        'read as far as they are intact', f'repair it with: bag_reindex {path}']
    assert 'Files:             stereo_run_0.mcap\n' in reader.info()
    empty = tmp_path / 'nothing'
    empty.mkdir()
    with pytest.raises(ValueError, match=r'not a rosbag2 bag folder: metadata\.yaml is '
                                         r'missing and it holds no \.mcap file'):
        BagReader(empty)
    with pytest.raises(FileNotFoundError):
        BagReader(tmp_path / 'does_not_exist')


def edit_metadata(path, edit):
    meta_path = path / 'metadata.yaml'
    data = yaml.safe_load(meta_path.read_text())
    edit(data['rosbag2_bagfile_information'])
    meta_path.write_text(yaml.safe_dump(data))


@pytest.mark.parametrize('key', [
    'version', 'storage_identifier', 'duration', 'starting_time', 'message_count',
    'topics_with_message_count', 'relative_file_paths', 'compression_format',
    'compression_mode', 'files', 'custom_data', 'ros_distro'])
def test_metadata_missing_key(recorded, key):
    path, _ = recorded
    edit_metadata(path, lambda info: info.pop(key))
    with pytest.raises(ValueError, match=rf'metadata\.yaml: .*{key} is missing'):
        BagReader(path)


@pytest.mark.parametrize('field', ['name', 'type', 'serialization_format',
                                   'offered_qos_profiles', 'type_description_hash'])
def test_metadata_missing_topic_key(recorded, field):
    path, _ = recorded
    edit_metadata(path, lambda info: info['topics_with_message_count'][1][
        'topic_metadata'].pop(field))
    with pytest.raises(ValueError,
                       match=rf'topics_with_message_count\[1\]\.topic_metadata\.{field} is '):
        BagReader(path)


def test_metadata_wrong_types_and_broken_yaml(recorded):
    path, _ = recorded
    saved = (path / 'metadata.yaml').read_text()
    edit_metadata(path, lambda info: info.update(message_count='many'))
    with pytest.raises(ValueError, match='message_count must be a non-negative integer'):
        BagReader(path)
    (path / 'metadata.yaml').write_text(saved)
    edit_metadata(path, lambda info: info['topics_with_message_count'][0]['topic_metadata'][
        'offered_qos_profiles'][0].pop('reliability'))
    with pytest.raises(ValueError, match=r'offered_qos_profiles\[0\]\.reliability is missing'):
        BagReader(path)
    (path / 'metadata.yaml').write_text(saved)
    edit_metadata(path, lambda info: info.update(relative_file_paths=['other_0.mcap']))
    with pytest.raises(ValueError, match=r"bag file 'other_0\.mcap' .* is missing"):
        BagReader(path)
    (path / 'metadata.yaml').write_text('rosbag2_bagfile_information: {version: [9\n')
    with pytest.raises(ValueError, match='not valid YAML'):
        BagReader(path)
    (path / 'metadata.yaml').write_text('')
    with pytest.raises(ValueError, match='rosbag2_bagfile_information is missing'):
        BagReader(path)
    (path / 'metadata.yaml').write_bytes(b'\xff\xfe\x00garbage')
    with pytest.raises(ValueError, match='metadata'):
        BagReader(path)


def test_copied_bag_folder_keeps_working(recorded, tmp_path):
    path, expected = recorded
    copy = tmp_path / 'copy'
    shutil.copytree(path, copy)
    assert BagReader(copy).message_count == len(expected)  # file names stay stereo_run_0
