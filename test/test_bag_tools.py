"""bag_play keeps the recorded timing; bag_record loses nothing on Ctrl-C; bag_info reports."""

import os
import shutil
import signal
import subprocess
import sys
import time

from geometry_msgs.msg import PoseStamped
import pytest
import rclpy
from vcs_ibvs.io import ros
from vcs_ibvs.io.bag import BagReader, BagWriter, writer as bag_writer
from vcs_ibvs.nodes import bag_info, bag_record
from vcs_ibvs.nodes.bag_play import BagPlayer, main, parse
from vcs_ibvs.nodes.inprocess import Harness

pytestmark = pytest.mark.ros

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
START = 1_700_000_000_000_000_000
PERIOD = 50_000_000  # 50 ms
IDENTITY = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]


@pytest.fixture
def bag(tmp_path):
    path = str(tmp_path / 'poses')
    with BagWriter(path) as writer:
        for k in range(10):
            msg = ros.pose_msg(START + k * PERIOD, 'x', [k, 0.0, 0.0], IDENTITY)
            writer.write('/poses', msg, START + k * PERIOD)
    return path


def play(bag, topic='/poses', timeout=10.0, player_out=None, **options):
    h = Harness(lambda ctx, _: BagPlayer(bag, context=ctx, **options))
    h.listen(PoseStamped, topic)
    player = h.nodes[0]
    t0 = time.monotonic()
    h.spin_until(lambda: player.done or len(h.received[topic]) >= 25, timeout)
    elapsed = time.monotonic() - t0
    h.spin_for(0.2)
    got = [ros.to_ns(m.header.stamp) for m in h.received[topic]]
    if player_out is not None:
        player_out.append(player)
    h.close()
    return got, elapsed


@pytest.mark.slow
def test_plays_every_message_in_order_at_the_recorded_pace(bag):
    got, elapsed = play(bag)
    assert got == [START + k * PERIOD for k in range(10)]
    assert 0.4 <= elapsed < 2.0  # 9 periods of 50 ms
    fast, elapsed_fast = play(bag, rate=3.0)
    assert fast == got and elapsed_fast < elapsed


@pytest.mark.slow
def test_start_offset_remap_and_loop(bag):
    got, _ = play(bag, start_offset=0.2)
    assert got[0] == START + 4 * PERIOD and len(got) == 6
    got, _ = play(bag, topic='/renamed', remap={'/poses': '/renamed'})
    assert len(got) == 10
    got, _ = play(bag, loop=True, rate=5.0)
    assert len(got) >= 20 and got[10] == START  # started over


def test_cli_options_and_errors(tmp_path, capsys):
    opts, ros_args = parse(['b', '--rate', '2', '--remap', '/a:=/b', '--ros-args', '-r',
                            '__ns:=/x'])
    assert opts.rate == 2.0 and opts.remap == {'/a': '/b'} and ros_args[0] == '--ros-args'
    with pytest.raises(SystemExit):
        parse(['b', '--remap', 'nonsense'])
    bad = tmp_path / 'bad.mcap'
    bad.write_bytes(b'garbage')
    assert bag_info.main([str(bad)]) == 1
    assert 'not a valid MCAP' in capsys.readouterr().err


def test_bag_info_summary(bag, capsys):
    assert bag_info.main([bag]) == 0
    out = capsys.readouterr().out
    assert 'Messages:' in out and '/poses' in out and 'geometry_msgs/msg/PoseStamped' in out


@pytest.fixture
def unknown_type_bag(tmp_path, monkeypatch):
    """Return a bag of /poses and a topic /foo of a type that is not installed."""
    path = str(tmp_path / 'mixed')
    known = bag_writer.message_definition
    monkeypatch.setattr(bag_writer, 'message_definition', lambda t: (
        ('ros2msg', 'int32 x') if t.startswith('foo_msgs/') else known(t)))
    with BagWriter(path) as writer:
        writer.add_topic('/foo', 'foo_msgs/msg/Bar')
        for k in range(10):
            writer.write('/foo', b'\x00\x01\x00\x00\x07\x00\x00\x00', START + k * PERIOD)
            msg = ros.pose_msg(START + k * PERIOD, 'x', [k, 0.0, 0.0], IDENTITY)
            writer.write('/poses', msg, START + k * PERIOD)
    return path


def test_a_topic_of_an_unknown_type_is_skipped_with_a_warning(unknown_type_bag, capfd):
    players = []
    got, _ = play(unknown_type_bag, player_out=players)
    assert got == [START + k * PERIOD for k in range(10)]
    assert players[0].skipped == {'/foo': 'foo_msgs/msg/Bar'}
    assert players[0].played == 10
    assert "skipping topic /foo: unknown message type 'foo_msgs/msg/Bar'" in capfd.readouterr().err
    # only when nothing is playable is the bag refused
    assert main([unknown_type_bag, '--topics', '/foo']) == 1
    err = capfd.readouterr().err
    assert ('no topic to play: the message types of /foo (foo_msgs/msg/Bar) are not '
            'installed') in err and 'Traceback' not in err


def test_plays_what_a_recording_that_did_not_close_holds(bag, tmp_path, capfd):
    killed = tmp_path / 'killed'
    killed.mkdir()
    with BagWriter(tmp_path / 'running') as writer:
        for k in range(10):
            writer.write('/poses', ros.pose_msg(START + k * PERIOD, 'x', [k, 0.0, 0.0],
                                                IDENTITY), START + k * PERIOD)
        writer.flush()
        writer.write('/poses', ros.pose_msg(START, 'x', [0, 0, 0], IDENTITY), START + 10 * PERIOD)
        # what kill -9 now would leave: the file as it is, no metadata.yaml
        shutil.copy(tmp_path / 'running' / 'running_0.mcap', killed / 'killed_0.mcap')
    got, _ = play(str(killed))
    assert got == [START + k * PERIOD for k in range(10)]
    err = capfd.readouterr().err
    assert 'the bag was not closed (metadata.yaml is missing)' in err
    assert 'killed_0.mcap: recovered 10 complete messages' in err
    assert f'repair it with: bag_reindex {killed}' in err


def one_line_error(capsys):
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and 'Traceback' not in err, err
    return err


def test_start_offset_and_rate_out_of_range_are_refused(bag, capsys):
    assert main([bag, '--start-offset', '1000']) == 2  # a usage error, as argparse's
    assert one_line_error(capsys) == (
        f'bag_play: error: {bag}: start offset 1000 s is beyond the end of the bag (duration '
        '0.450 s) (see --help)\n')
    assert main([bag, '--topics', '/poses/left']) == 2
    assert one_line_error(capsys) == (
        f'bag_play: error: --topics /poses/left: none is in {bag} (/poses) (see --help)\n')
    got, _ = play(bag, start_offset=0.45)  # the last message is at the end
    assert got == [START + 9 * PERIOD]
    for args, problem in ((['--start-offset', '-1'], '--start-offset must be a non-negative '
                           'number of seconds, got -1'),
                          (['--rate', '0'], '--rate must be a positive number, got 0'),
                          (['--rate', '-2'], '--rate must be a positive number, got -2'),
                          (['--rate', 'nan'], '--rate must be a positive number, got nan')):
        with pytest.raises(SystemExit) as exit_info:
            parse([bag] + args)
        assert exit_info.value.code == 2
        assert one_line_error(capsys) == f'bag_play: error: {problem} (see --help)\n'
    with pytest.raises(ValueError, match='start-offset must be a non-negative'):
        BagPlayer(bag, start_offset=-1.0)


def test_record_chunk_options_are_checked(tmp_path, capsys):
    for args in (['--max-chunk-interval', '0'], ['--max-chunk-size', '-5']):
        with pytest.raises(SystemExit) as exit_info:
            bag_record.main([str(tmp_path / 'r'), '/x'] + args)
        assert exit_info.value.code == 2
        assert f'bag_record: error: {args[0]} must be positive' in one_line_error(capsys)
    assert not os.path.exists(tmp_path / 'r')


@pytest.mark.process
@pytest.mark.parametrize('stop', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_record_until_ctrl_c_keeps_every_message(tmp_path, stop):
    out = str(tmp_path / 'recorded')
    proc = subprocess.Popen([sys.executable, '-m', 'vcs_ibvs.nodes.bag_record', out, '/poses'],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    h = Harness()
    pub = h.publisher(PoseStamped, '/poses')
    try:
        assert h.wait_for_subscribers(pub, timeout=20.0), 'recorder never subscribed'
        h.spin_for(0.5)
        for k in range(25):
            pub.publish(ros.pose_msg(START + k, 'x', [k, 0, 0], IDENTITY))
            h.spin_for(0.01)
        h.spin_for(0.5)
        proc.send_signal(stop)
        _, err = proc.communicate(timeout=20)
    finally:
        h.close()
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    reader = BagReader(out)
    stamps = [ros.to_ns(reader.deserialize(t, d).header.stamp)
              for _, t, _, d in reader.messages()]
    assert stamps == [START + k for k in range(25)]
    # the publisher's send time is recorded (DDS source timestamp), before the receive time
    sent = [(log, publish) for _, _, log, _, publish in reader.messages(publish_time=True)]
    assert all(0 <= log - publish < 5e9 for log, publish in sent), sent[:3]
    assert any(log != publish for log, publish in sent)
    assert '25 messages' in err


def test_timed_topics_get_their_send_times_under_the_events_executor(tmp_path):
    # rclpy 7.1's EventsExecutor calls no callback with message info: the recorder's
    # companion records the timed topics' send times on an executor of its own
    from vcs_ibvs.nodes.executors import make_executor
    h = Harness()
    poses, others = h.publisher(PoseStamped, '/poses'), h.publisher(PoseStamped, '/others')
    spinner = make_executor('events', context=h.context)
    recorder = bag_record.BagRecorder(str(tmp_path / 'r'), ['/poses', '/others'],
                                      context=h.context, publish_times=False,
                                      timed_topics=['poses'])
    spinner.add_node(recorder)
    try:
        def spin(seconds):
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                spinner.spin_once(timeout_sec=0.01)
                h.executor.spin_once(timeout_sec=0.01)
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and not (poses.get_subscription_count() and
                                                   others.get_subscription_count()):
            spin(0.1)
        assert poses.get_subscription_count() and others.get_subscription_count()
        for k in range(10):
            poses.publish(ros.pose_msg(START + k, 'x', [k, 0, 0], IDENTITY))
            others.publish(ros.pose_msg(START + k, 'x', [k, 0, 0], IDENTITY))
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and recorder.recorded < 20:
            spin(0.05)
    finally:
        recorder.close()
        spinner.shutdown()
        recorder.destroy_node()
        h.close()
    sent = {}
    for topic, _, log, _, publish in BagReader(str(tmp_path / 'r')).messages(publish_time=True):
        sent.setdefault(topic, []).append((log, publish))
    assert len(sent['/poses']) == len(sent['/others']) == 10
    assert all(0 < log - publish < 5e9 for log, publish in sent['/poses']), sent['/poses'][:3]
    assert all(log == publish for log, publish in sent['/others'])  # no send time there


@pytest.fixture
def camera_bag(tmp_path):
    """Return a bag of 5 frames: camera_info and a compressed image per camera, and /poses."""
    from sensor_msgs.msg import CameraInfo, CompressedImage
    from std_msgs.msg import Header
    path = str(tmp_path / 'cameras')
    with BagWriter(path) as writer:
        for k in range(5):
            stamp, header = START + k * PERIOD, Header(stamp=ros.from_ns(START + k * PERIOD))
            for side in ('left', 'right'):
                writer.write(f'/stereo/{side}/camera_info', CameraInfo(header=header), stamp)
                writer.write(f'/stereo/{side}/image_raw/compressed',
                             CompressedImage(header=header, format='jpeg', data=b'x'), stamp)
            writer.write('/poses', ros.pose_msg(stamp, 'x', [k, 0.0, 0.0], IDENTITY), stamp)
    return path


CAMERA_TOPICS = [f'/stereo/{s}/{t}' for s in ('left', 'right')
                 for t in ('camera_info', 'image_raw/compressed')]


@pytest.mark.slow
def test_play_waits_for_a_subscriber_of_every_camera_topic(camera_bag, capfd):
    from sensor_msgs.msg import CameraInfo, CompressedImage
    h = Harness(lambda ctx, _: BagPlayer(camera_bag, context=ctx))
    try:
        player = h.nodes[0]
        h.listen(PoseStamped, '/poses')
        h.spin_for(1.5)  # /poses has a listener, the camera topics have none: no message yet
        assert player.played == 0 and not player.done and player.waiting == CAMERA_TOPICS
        for topic in CAMERA_TOPICS[:3]:
            h.listen(CameraInfo if topic.endswith('info') else CompressedImage, topic)
        h.spin_for(1.0)
        assert player.played == 0  # one camera topic still without a subscriber
        h.listen(CompressedImage, CAMERA_TOPICS[3])
        assert h.spin_until(lambda: player.done, 20.0)
        h.spin_for(0.3)
        # every message reached its subscriber, the first frame's too
        for topic in CAMERA_TOPICS + ['/poses']:
            assert [ros.to_ns(m.header.stamp) for m in h.received[topic]] == \
                [START + k * PERIOD for k in range(5)], topic
        assert player.played == 25 and not player.error
    finally:
        h.close()
    err = capfd.readouterr().err
    assert ('waiting up to 30 s for a subscriber on each of /stereo/left/camera_info, '
            '/stereo/left/image_raw/compressed, /stereo/right/camera_info, '
            '/stereo/right/image_raw/compressed (--no-wait plays at once)') in err
    assert '/stereo/right/image_raw/compressed: 1 subscriber after' in err
    assert 'every topic waited for has a subscriber after' in err


@pytest.mark.slow
def test_play_without_subscribers_times_out_or_plays_at_once(camera_bag, capfd):
    started = time.monotonic()
    assert main([camera_bag, '--wait-timeout', '1.5']) == 1
    assert time.monotonic() - started >= 1.5
    err = capfd.readouterr().err
    assert ('bag_play: no subscriber after 1.5 s on /stereo/left/camera_info, '
            '/stereo/left/image_raw/compressed, /stereo/right/camera_info, '
            '/stereo/right/image_raw/compressed; nothing played: start the nodes that '
            'subscribe them first, raise --wait-timeout, or play at once with --no-wait') in err
    assert 'Traceback' not in err
    assert main([camera_bag, '--no-wait', '--rate', '10']) == 0
    assert 'played 25 messages' in capfd.readouterr().err


@pytest.mark.slow
def test_play_waits_for_the_topics_named_only(camera_bag, capfd):
    h = Harness(lambda ctx, _: BagPlayer(camera_bag, wait_for=['/renamed'], context=ctx,
                                         remap={'/poses': '/renamed'}))
    try:
        player = h.nodes[0]
        assert player.waiting == ['/poses']  # the remapped name names the recorded topic
        h.spin_for(1.0)
        assert player.played == 0
        h.listen(PoseStamped, '/renamed')
        assert h.spin_until(lambda: player.done, 20.0)
        h.spin_for(0.3)
        assert len(h.received['/renamed']) == 5
    finally:
        h.close()
    assert 'waiting up to 30 s for a subscriber on each of /renamed (recorded as /poses)' in \
        capfd.readouterr().err
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        with pytest.raises(ValueError, match='--wait-for /nope: not a topic this bag plays'):
            BagPlayer(camera_bag, wait_for=['/nope'], context=context)
    finally:
        rclpy.shutdown(context=context)


def test_wait_options_are_checked(camera_bag, capsys):
    assert parse([camera_bag])[0].wait_for is None  # the default: the camera topics
    assert parse([camera_bag, '--no-wait'])[0].wait_for == []
    assert parse([camera_bag, '--wait-for', '/a', '/b'])[0].wait_for == ['/a', '/b']
    for args, problem in ((['--wait-timeout', '0'], '--wait-timeout must be a positive number '
                           'of seconds (inf: no limit), got 0'),
                          (['--wait-timeout', 'nan'], '--wait-timeout must be a positive '
                           'number of seconds (inf: no limit), got nan')):
        with pytest.raises(SystemExit) as exit_info:
            parse([camera_bag] + args)
        assert exit_info.value.code == 2
        assert one_line_error(capsys) == f'bag_play: error: {problem} (see --help)\n'
    with pytest.raises(SystemExit):
        parse([camera_bag, '--no-wait', '--wait-for', '/a'])


class Recorded:
    """A publisher stand-in that records when each message was published."""

    def __init__(self, pub, times):
        self.pub, self.times = pub, times

    def publish(self, data):
        self.times.append(time.monotonic())
        self.pub.publish(data)

    def __getattr__(self, name):
        return getattr(self.pub, name)


@pytest.mark.parametrize('catch_up', [False, True], ids=['paced', 'catch_up'])
def test_a_player_behind_plays_later_instead_of_in_a_burst(bag, catch_up):
    h = Harness(lambda ctx, _: BagPlayer(bag, context=ctx, catch_up=catch_up))
    h.listen(PoseStamped, '/poses')
    player, times = h.nodes[0], []
    player.pubs['/poses'] = Recorded(player.pubs['/poses'], times)

    def stall():  # a stalled process: nothing runs for 0.2 s after the second message
        if len(times) >= 2:
            timer.cancel()
            time.sleep(0.2)
    timer = h.probe.create_timer(0.01, stall)
    try:
        assert h.spin_until(lambda: player.done, 10.0)
    finally:
        h.close()
    gaps = [b - a for a, b in zip(times, times[1:])]
    assert len(times) == 10
    if catch_up:  # rosbag2's way: the messages due meanwhile go at once
        assert min(gaps) < 0.005 and player.shifted_s == 0.0
    else:  # every gap at least the recorded 50 ms less the 20 ms a message may be late
        assert min(gaps) >= 0.05 - 0.02 - 1e-3, gaps
        assert player.shifted_s >= 0.1


@pytest.mark.slow
def test_play_stays_a_second_after_its_last_message(bag, capfd):
    started = time.monotonic()
    assert main([bag, '--no-wait']) == 0
    assert time.monotonic() - started >= 0.45 + 1.0  # the bag, then LINGER_S
    assert 'played 10 messages' in capfd.readouterr().err


# bag_record with its file on a disk that fills after ROOM bytes (and stays full), as a full
# disk answers: OSError ENOSPC from the file's raw writes
FULL_DISK_RECORDER = """
import errno, io, os, sys
sys.argv[0] = 'bag_record'
from vcs_ibvs.io.bag import writer


class FullDisk(io.FileIO):
    room = 400000

    def write(self, data):
        if len(data) > FullDisk.room:
            FullDisk.room = 0
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        FullDisk.room -= len(data)
        return super().write(data)


writer.open = lambda path, mode: io.BufferedWriter(FullDisk(path, mode))
from vcs_ibvs.nodes.bag_record import main
sys.exit(main())
"""


@pytest.mark.process
def test_record_on_a_full_disk_ends_with_one_line_and_keeps_what_was_written(tmp_path):
    from std_msgs.msg import String
    out = str(tmp_path / 'full')
    proc = subprocess.Popen([sys.executable, '-c', FULL_DISK_RECORDER, out, '/chatter'],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    h = Harness()
    pub = h.publisher(String, '/chatter')
    try:
        assert h.wait_for_subscribers(pub, timeout=20.0), 'recorder never subscribed'
        deadline = time.monotonic() + 60.0
        while proc.poll() is None and time.monotonic() < deadline:
            # a new 6 kB of noise each (3 kB in zstd chunks): the disk is full in ~3 s
            pub.publish(String(data=os.urandom(3000).hex()))
            h.spin_for(0.01)
        _, err = proc.communicate(timeout=20)
    finally:
        h.close()
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err  # not three chained tracebacks
    assert lines[0].startswith(f'bag_record: {out}: No space left on device after ')
    assert lines[0].endswith(f'repair the bag with: bag_reindex {out}')
    kept = sum(1 for _ in BagReader(out).messages())  # the chunks written before: readable
    assert kept > 0


@pytest.mark.slow
@pytest.mark.parametrize('acked', [True, False])
def test_play_holds_the_second_frame_until_the_first_is_acknowledged(camera_bag, capfd,
                                                                     acked):
    """A subscriber matched late has heard the first frame once it has acknowledged it."""
    from sensor_msgs.msg import CameraInfo, CompressedImage
    h = Harness(lambda ctx, _: BagPlayer(camera_bag, context=ctx))
    try:
        player = h.nodes[0]
        calls = []

        def slow_ack(timeout):  # a subscriber's acknowledgment 0.4 s after the first frame
            calls.append(player.played)
            time.sleep(0.4)  # the stimulus: the acknowledgment's delay
            return acked
        player.pubs[CAMERA_TOPICS[1]].wait_for_all_acked = slow_ack
        poses, sent = player.pubs['/poses'], []

        def publish(data):  # when each frame is sent
            sent.append(time.monotonic())
            type(poses).publish(poses, data)
        poses.publish = publish
        for topic in CAMERA_TOPICS:
            h.listen(CameraInfo if topic.endswith('info') else CompressedImage, topic)
        h.listen(PoseStamped, '/poses')
        assert h.spin_until(lambda: player.done, 20.0)
        h.spin_for(0.3)
    finally:
        h.close()
    assert calls == [5]  # once, after the first frame's five messages
    assert [ros.to_ns(m.header.stamp) for m in h.received['/poses']] == \
        [START + k * PERIOD for k in range(5)]  # every frame played
    assert sent[1] - sent[0] >= 0.4  # held for the acknowledgment
    assert all(b - a >= 0.045 for a, b in zip(sent[1:], sent[2:]))  # then at the bag's pace
    err = capfd.readouterr().err
    assert ('the first frame was not acknowledged within 5 s on '
            '/stereo/left/image_raw/compressed: playing on' in err) == (not acked)
