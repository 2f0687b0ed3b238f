"""A recording that did not close: read up to its last chunk, repaired by bag_reindex."""

import os
import signal
import subprocess
import sys
import warnings

from mcap.reader import make_reader
import pytest
from std_msgs.msg import String
from vcs_ibvs import atomic
from vcs_ibvs.io.bag import BagReader, BagWriter, reindex, repair
from vcs_ibvs.nodes import bag_info, bag_reindex
from vcs_ibvs.studies.bag_crash import kill_recording
import yaml

pytestmark = pytest.mark.process

T0 = 1_700_000_000_000_000_000
PERIOD = 10_000_000
FLUSHED, IN_MEMORY = 60, 40

# A writer killed (SIGKILL, no handler runs) with FLUSHED messages in the file and IN_MEMORY
# more in the chunk it was building.
KILLED_WRITER = f"""
import os, signal, sys
from std_msgs.msg import String
from vcs_ibvs.io.bag import BagWriter
writer = BagWriter(sys.argv[1], chunk_size=4096, custom_data={{'run': 'crash'}})
writer.add_topic('/other', 'std_msgs/msg/Empty', qos={{'durability': 'transient_local'}})
for k in range({FLUSHED + IN_MEMORY}):
    if k in (20, {FLUSHED}):
        writer.flush()
    writer.write('/s', String(data=f'm{{k}}'), {T0} + k * {PERIOD})
os.kill(os.getpid(), signal.SIGKILL)
"""


def texts(reader):
    return [BagReader.deserialize(t, d).data for _, t, _, d in reader.messages()]


@pytest.fixture
def killed(tmp_path):
    """Return the bag folder a killed writer left (its .mcap, no metadata.yaml)."""
    path = tmp_path / 'killed'
    proc = subprocess.run([sys.executable, '-c', KILLED_WRITER, str(path)], timeout=60)
    assert proc.returncode == -signal.SIGKILL
    assert os.listdir(path) == ['killed_0.mcap']
    return path


def test_killed_writer_leaves_a_bag_read_up_to_its_last_chunk(killed, capsys):
    for source in (killed, killed / 'killed_0.mcap'):  # the folder and the file itself
        reader = BagReader(source)
        assert not reader.intact
        assert reader.message_count == FLUSHED and reader.topic_counts() == {
            '/other': 0, '/s': FLUSHED}
        assert texts(reader) == [f'm{k}' for k in range(FLUSHED)]
        assert reader.start_ns == T0 and reader.duration_ns == (FLUSHED - 1) * PERIOD
        assert reader.ros_distro == 'jazzy'  # from the rosbag2 record written on open
        (line,) = [w for w in reader.warnings if 'recovered' in w]
        size = os.path.getsize(killed / 'killed_0.mcap')
        assert line.endswith(f'killed_0.mcap: recovered {FLUSHED} complete messages '
                             f'(0.{(FLUSHED - 1) * PERIOD:09d} s of data); reading stopped at '
                             f'byte {size} of {size}: the file ends without a summary (the '
                             'recording was not closed)')
        assert reader.warnings[-1] == f'repair it with: bag_reindex {source}'
    assert bag_info.main([str(killed)]) == 0
    out, err = capsys.readouterr()
    assert f'Messages:          {FLUSHED}\n' in out and 'Topic: /s | Type: std_msgs/msg/String'
    assert 'Warnings:          ' in out and 'the bag was not closed (metadata.yaml is missing)' \
        in out and f'repair it with: bag_reindex {killed}' in out
    assert err.count('bag_info: warning: ') == 3 and f'recovered {FLUSHED} complete' in err


def test_reindex_repairs_the_bag_for_every_reader(killed, tmp_path, capsys):
    assert bag_reindex.main([str(killed)]) == 0
    out = capsys.readouterr().out
    assert f'rewritten with its {FLUSHED} intact messages and a summary' in out
    assert f'metadata.yaml: written ({FLUSHED} messages, 2 topics' in out
    assert sorted(os.listdir(killed)) == ['killed_0.mcap', 'metadata.yaml']
    reader = BagReader(killed)
    assert reader.intact and reader.warnings == [] and reader.message_count == FLUSHED
    assert texts(reader) == [f'm{k}' for k in range(FLUSHED)]
    # metadata.yaml as the writer would have written it, closed after those messages
    reference = tmp_path / 'reference' / 'killed'
    with BagWriter(reference, custom_data={'run': 'crash'}) as writer:
        writer.add_topic('/other', 'std_msgs/msg/Empty', qos={'durability': 'transient_local'})
        for k in range(FLUSHED):
            writer.write('/s', String(data=f'm{k}'), T0 + k * PERIOD)
    assert yaml.safe_load((killed / 'metadata.yaml').read_text()) == yaml.safe_load(
        (reference / 'metadata.yaml').read_text())
    with open(killed / 'killed_0.mcap', 'rb') as f:
        summary = make_reader(f).get_summary()
        assert summary.statistics.message_count == FLUSHED
        assert summary.statistics.chunk_count > 1  # the recorded chunks are kept
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import Reader
    with Reader(killed) as bag:
        assert bag.message_count == FLUSHED and bag.ros_distro == 'jazzy'
        assert sum(1 for _ in bag.messages()) == FLUSHED
    with AnyReader([killed]) as bag:
        assert [bag.deserialize(raw, c.msgtype).data for c, _, raw in bag.messages()] == [
            f'm{k}' for k in range(FLUSHED)]
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', DeprecationWarning)
        from mcap_ros2.reader import read_ros2_messages
    assert [m.ros_msg.data for m in read_ros2_messages(str(killed / 'killed_0.mcap'))] == [
        f'm{k}' for k in range(FLUSHED)]
    assert bag_reindex.main([str(killed)]) == 0  # again: nothing left to rewrite
    assert 'complete (60 messages), kept as it is' in capsys.readouterr().out


def test_an_interrupted_reindex_loses_nothing(killed, monkeypatch):
    original = (killed / 'killed_0.mcap').read_bytes()
    calls = []

    def interrupted(*args, **kwargs):  # Ctrl-C in the middle of the rewrite
        calls.append(args)
        if len(calls) == 30:
            raise KeyboardInterrupt
        return inner(*args, **kwargs)

    inner = repair.Writer.add_message
    monkeypatch.setattr(repair.Writer, 'add_message', interrupted)
    with pytest.raises(KeyboardInterrupt):
        reindex(killed)
    monkeypatch.undo()
    assert os.listdir(killed) == ['killed_0.mcap']
    assert (killed / 'killed_0.mcap').read_bytes() == original
    # a reindex killed outright leaves its temporary file: the next one replaces it
    (killed / 'killed_0.mcap.reindex').write_bytes(original[:100])
    monkeypatch.setattr(atomic, 'write_text', lambda *a: (_ for _ in ()).throw(OSError(28)))
    with pytest.raises(OSError):  # the file is repaired, then the disk is full
        reindex(killed)
    monkeypatch.undo()
    assert os.listdir(killed) == ['killed_0.mcap']
    assert BagReader(killed).message_count == FLUSHED  # complete file, not closed folder
    reindex(killed)
    assert BagReader(killed).intact and texts(BagReader(killed)) == [
        f'm{k}' for k in range(FLUSHED)]


def test_reindex_of_a_closed_bag_keeps_its_file(tmp_path, capsys):
    path = tmp_path / 'closed'
    with BagWriter(path) as writer:
        writer.write('/s', String(data='x'), T0)
    data = (path / 'closed_0.mcap').read_bytes()
    meta = yaml.safe_load((path / 'metadata.yaml').read_text())
    (path / 'metadata.yaml').write_text('garbage: [')
    assert bag_reindex.main([str(path)]) == 0
    assert (path / 'closed_0.mcap').read_bytes() == data
    assert yaml.safe_load((path / 'metadata.yaml').read_text()) == meta
    assert bag_reindex.main([str(tmp_path / 'missing')]) == 1
    assert 'bag_reindex: no rosbag2 bag folder or MCAP file at' in capsys.readouterr().err
    (tmp_path / 'empty').mkdir()
    assert bag_reindex.main([str(tmp_path / 'empty')]) == 1


def test_bag_record_killed_loses_at_most_a_second(tmp_path):
    """The recorder's chunks go to the file every 0.5 s: kill -9 loses about that much."""
    figures = kill_recording(tmp_path / 'rec', seconds=3.0, rate=20.0, payload=4000)
    print(figures)
    assert figures['published'] == 60
    assert figures['lost_s'] <= 1.0, figures
    assert figures['missing_before'] == 0, figures
    assert figures['recovered'] >= figures['published'] - 20, figures
    assert any('not closed' in w for w in figures['warnings'])
