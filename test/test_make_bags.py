"""The bag generator: short bags written into tmp_path, and the shipped bags under bags/."""

import os

import cv2
import numpy as np
import pytest
from vcs_ibvs.core.composite import VirtualCompositeCamera
from vcs_ibvs.core.marker import Marker
from vcs_ibvs.generators import make_bags as mb
from vcs_ibvs.io import ros
from vcs_ibvs.io.bag import BagReader

pytestmark = pytest.mark.unit

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHIPPED = os.path.join(ROOT, 'bags')
IMAGES = [mb.image_topic(s) for s in ('left', 'right')]
INFOS = [mb.info_topic(s) for s in ('left', 'right')]
POSES = [mb.pose_topic(r) for r in mb.ROLES]


@pytest.fixture(scope='module')
def camera():
    return VirtualCompositeCamera.from_yaml(mb.default_rig())


@pytest.fixture(scope='module')
def renderer(camera):
    return mb.renderer_for(camera)


def read(path):
    """Return {topic: [(log_time, message)]} of a bag."""
    out = {}
    for topic, log_time, msg in BagReader(path).read_messages():
        out.setdefault(topic, []).append((log_time, msg))
    return out


def points(msg):
    return np.array([[p.x, p.y] for p in msg.polygon.points])


@pytest.mark.slow
@pytest.mark.parametrize('name, frames', [('moving_target', 3),
                                          ('blur_noise_occlusion', (0, 1, 17))])
def test_short_bag(tmp_path, camera, renderer, name, frames):
    indices = list(range(frames)) if isinstance(frames, int) else list(frames)
    summary = mb.write_bag(name, tmp_path / name, frames=frames, renderer=renderer)
    reader = BagReader(tmp_path / name)
    assert reader.topics() == mb.TOPICS
    assert os.path.isfile(tmp_path / name / f'{name}_0.mcap')
    occluded = [k for k in indices if name == 'blur_noise_occlusion' and k in mb.OCCLUDED_FRAMES]
    counts = {t: len(indices) for t in mb.TOPICS}
    counts[mb.corners_topic('target')] -= len(occluded)
    assert reader.topic_counts() == counts
    assert summary['messages'] == reader.message_count == sum(counts.values())
    assert summary['bytes'] == reader.size
    messages = read(tmp_path / name)
    stamps = [mb.START_NS + k * 100_000_000 for k in indices]
    for topic in IMAGES + INFOS + POSES + [mb.corners_topic('end_effector')]:
        assert [t for t, _ in messages[topic]] == stamps, topic
        assert [ros.to_ns(m.header.stamp) for _, m in messages[topic]] == stamps, topic
    target_corners = messages.get(mb.corners_topic('target'), [])
    visible = [s for k, s in zip(indices, stamps) if k not in occluded]
    assert [ros.to_ns(m.header.stamp) for _, m in target_corners] == visible
    assert [t for t, _ in target_corners] == visible
    for topic in IMAGES:
        for _, msg in messages[topic]:
            assert msg.format == 'mono8; jpeg compressed mono8'
            image = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_UNCHANGED)
            assert image is not None and image.shape == (480, 640) and image.dtype == np.uint8
    for _, msg in messages[INFOS[0]]:
        assert ros.to_ns(msg.header.stamp) in stamps and msg.width == 640 and msg.height == 480

    base = mb.base_markers(camera)
    by_stamp = {role: {ros.to_ns(m.header.stamp): m for _, m in
                       messages.get(mb.corners_topic(role), [])} for role in mb.ROLES}
    for k, stamp in zip(indices, stamps):
        frame = mb.scene_frame(name, k, camera, base)
        _, _, truth = renderer.render(list(frame.markers.values()))
        for role, marker in frame.markers.items():
            # pose: marker center minus origin_in_left, marker rotation, frame vcs_0w
            pose = messages[mb.pose_topic(role)][indices.index(k)][1]
            assert pose.header.frame_id == 'vcs_0w'
            position, rotation = ros.pose_from_msg(pose)
            assert np.allclose(position, marker.t - camera.origin_in_left, atol=1e-12)
            assert np.allclose(rotation, marker.R, atol=1e-9)
            msg = by_stamp[role].get(stamp)
            if role == 'target' and k in occluded:
                assert msg is None
                continue
            # corners: the renderer's exact corners, undistorted, 4 left then 4 right
            left, right = truth[marker.marker_id]
            expected = np.vstack([camera.rig.left.undistort_pixels(left),
                                  camera.rig.right.undistort_pixels(right)])
            assert np.abs(points(msg) - expected).max() < 1e-3
            # and the same as the ground-truth pose projected without distortion
            seen = Marker(marker.marker_id, mb.SIDE, rotation, position + camera.origin_in_left)
            ideal = np.vstack([camera.rig.left.project(seen.corners(), distort=False),
                               camera.rig.right.project(camera.rig.to_right(seen.corners()),
                                                        distort=False)])
            assert np.abs(points(msg) - ideal).max() < 1e-3


def test_frames_of_the_bags(camera):
    base = mb.base_markers(camera)
    still = mb.scene_frame('static', 29, camera, base)
    assert all(still.markers[r] is base[r] for r in mb.ROLES)
    assert still.effects['left'] == still.effects['right']
    moved = [mb.scene_frame('moving_target', k, camera, base) for k in range(mb.FRAMES)]
    assert all(f.markers['end_effector'] is base['end_effector'] for f in moved)
    path = np.array([f.markers['target'].t for f in moved])
    assert 0.1 < np.ptp(path[:, 0]) < 0.4 and np.abs(np.diff(path, axis=0)).max() < 0.05
    noisy = [mb.scene_frame('blur_noise_occlusion', k, camera, base) for k in range(mb.FRAMES)]
    gains = [f.effects['left'].gain for f in noisy]
    assert min(gains) == pytest.approx(0.8) and max(gains) == pytest.approx(1.1, abs=1e-3)
    assert [f.index for f in noisy if f.occluded] == list(mb.OCCLUDED_FRAMES)
    assert all(f.effects['left'].noise_sigma == 4 and f.effects['left'].blur_sigma == 0.7
               for f in noisy)
    lengths = [f.effects[s].motion_blur[0] for f in noisy for s in ('left', 'right')]
    assert 1.5 < np.mean(lengths) < 4
    with pytest.raises(ValueError, match='unknown bag'):
        mb.scene_frame('nope', 0, camera)


@pytest.mark.slow
def test_cli_replaces_a_bag(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(mb, 'FRAMES', 2)
    for _ in range(2):  # the second run replaces the first bag
        mb.main(['--out', str(tmp_path), '--only', 'static'])
    out = capsys.readouterr().out
    assert 'static' in out and '16 messages' in out and 'KB' in out
    assert sorted(os.listdir(tmp_path)) == ['static']
    assert BagReader(tmp_path / 'static').message_count == 16
    (tmp_path / 'other').mkdir()
    (tmp_path / 'other' / 'file').write_text('x')
    monkeypatch.setattr(mb, 'BAGS', mb.BAGS + ('other',))
    with pytest.raises(FileExistsError):
        mb.make_bags(str(tmp_path), only='other')


def test_shipped_bags():
    total = 0
    for name in mb.BAGS:
        folder = os.path.join(SHIPPED, name)
        assert os.path.isfile(os.path.join(folder, 'metadata.yaml')), name
        assert os.path.isfile(os.path.join(folder, f'{name}_0.mcap')), name
        reader = BagReader(folder)
        assert reader.topics() == mb.TOPICS
        occluded = len(mb.OCCLUDED_FRAMES) if name == 'blur_noise_occlusion' else 0
        counts = reader.topic_counts()
        assert counts[mb.corners_topic('target')] == mb.FRAMES - occluded
        assert all(counts[t] == mb.FRAMES for t in IMAGES + INFOS + POSES)
        assert reader.start_ns == mb.START_NS
        assert reader.duration_ns == (mb.FRAMES - 1) * mb.PERIOD_NS
        assert reader.metadata['custom_data']['vcs_ibvs.bag'] == name
        total += reader.size
    assert 'target:right:' in BagReader(os.path.join(SHIPPED, 'blur_noise_occlusion')) \
        .metadata['custom_data']['vcs_ibvs.occluded']
    assert total < 4 * 1024 * 1024
