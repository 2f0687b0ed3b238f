"""bag_play keeps the recorded timing; bag_record loses nothing on Ctrl-C; bag_info reports."""

import os
import signal
import subprocess
import sys
import time

from geometry_msgs.msg import PoseStamped
import pytest
from vcs_ibvs.io import ros
from vcs_ibvs.io.bag import BagReader, BagWriter
from vcs_ibvs.nodes import bag_info
from vcs_ibvs.nodes.bag_play import BagPlayer, parse
from vcs_ibvs.nodes.inprocess import Harness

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


def play(bag, topic='/poses', timeout=10.0, **options):
    h = Harness(lambda ctx, _: BagPlayer(bag, context=ctx, **options))
    h.listen(PoseStamped, topic)
    player = h.nodes[0]
    t0 = time.monotonic()
    h.spin_until(lambda: player.done or len(h.received[topic]) >= 25, timeout)
    elapsed = time.monotonic() - t0
    h.spin_for(0.2)
    got = [ros.to_ns(m.header.stamp) for m in h.received[topic]]
    h.close()
    return got, elapsed


def test_plays_every_message_in_order_at_the_recorded_pace(bag):
    got, elapsed = play(bag)
    assert got == [START + k * PERIOD for k in range(10)]
    assert 0.4 <= elapsed < 2.0  # 9 periods of 50 ms
    fast, elapsed_fast = play(bag, rate=3.0)
    assert fast == got and elapsed_fast < elapsed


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


def test_record_until_ctrl_c_keeps_every_message(tmp_path):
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
        proc.send_signal(signal.SIGINT)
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
    assert '25 messages' in err
