"""Diagnostics helpers: recent-window counts, the camera_info cache key, Jacobian layouts."""

from conftest import rig_path
import numpy as np
import pytest
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from vcs_ibvs.core.camera import camera_info_key
from vcs_ibvs.core.rig import StereoRig
from vcs_ibvs.io import ros
from vcs_ibvs.nodes.status import Latencies, RecentCounts

pytestmark = pytest.mark.unit


def test_recent_counts_keep_totals_and_forget_old_events():
    counts = RecentCounts(1.0, ('refused/features',))
    assert dict(counts) == {'refused/features': 0} and counts.recent(0.0) == dict(counts)
    counts.add('refused/features', 10.0)
    counts.add('refused/camera_info', 10.5)
    assert counts.recent(10.9) == {'refused/features': 1, 'refused/camera_info': 1}
    assert counts.recent(11.2) == {'refused/features': 0, 'refused/camera_info': 1}
    assert counts.recent(11.5) == {'refused/features': 0, 'refused/camera_info': 0}
    assert dict(counts) == {'refused/features': 1, 'refused/camera_info': 1}  # totals kept
    counts.add('refused/features', 20.0)
    assert counts.recent(3.0) == {'refused/features': 0, 'refused/camera_info': 0}  # clock back
    with pytest.raises(ValueError, match='window_s'):
        RecentCounts(0.0)


def test_recent_counts_bound_their_keys():
    counts = RecentCounts(1.0, max_keys=2)
    added = [counts.add(k, 0.0) for k in ('a', 'b', 'c', 'a', 'd')]
    assert added == ['a', 'b', 'other', 'a', 'other']
    assert dict(counts) == {'a': 2, 'b': 1, 'other': 2}


def test_camera_info_key_covers_every_field_the_camera_is_built_from():
    info = ros.camera_info_msg(StereoRig.from_yaml(rig_path('paper')).left, 0, 'left')
    key = camera_info_key(info)
    assert key == camera_info_key(ros.camera_info_msg(
        StereoRig.from_yaml(rig_path('paper')).left, 5, 'other_frame'))  # stamp, frame: same
    hash(key)
    for change in ('distortion_model', 'd', 'k', 'width', 'height'):
        other = ros.camera_info_msg(StereoRig.from_yaml(rig_path('paper')).left, 0, 'left')
        if change == 'distortion_model':
            other.distortion_model = 'equidistant'
        elif change in ('width', 'height'):
            setattr(other, change, getattr(other, change) + 2)
        else:
            values = list(getattr(other, change))
            values[0] += 1e-3
            setattr(other, change, values)
        assert camera_info_key(other) != key, change


def test_jacobian_layout_offset_is_named_in_the_refusal():
    J = np.arange(36.0).reshape(6, 6)
    msg = ros.matrix_msg(J)
    msg.layout.data_offset = 3
    with pytest.raises(ValueError) as err:
        ros.matrix_from_msg(msg, (6, 6))
    assert str(err.value) == ('matrix layout needs 36 values from data_offset 3, data has 33 '
                              'from there (36 in all)')
    msg.data = [-1.0] * 3 + list(J.ravel())
    assert np.array_equal(ros.matrix_from_msg(msg, (6, 6)), J)


def test_jacobian_row_stride_is_followed_or_refused():
    J = np.arange(36.0).reshape(6, 6)
    padded = np.hstack([J, np.full((6, 2), np.nan)])  # rows of 8, 2 values of padding each
    msg = Float64MultiArray(data=padded.ravel().tolist())
    msg.layout.dim = [MultiArrayDimension(label='rows', size=6, stride=48),
                      MultiArrayDimension(label='cols', size=6, stride=8)]
    assert np.array_equal(ros.matrix_from_msg(msg, (6, 6)), J)
    msg.layout.dim[1].stride = 0  # left unfilled: contiguous rows
    msg.data = J.ravel().tolist()
    assert np.array_equal(ros.matrix_from_msg(msg, (6, 6)), J)
    msg.layout.dim[1].stride = 5
    with pytest.raises(ValueError, match=r'row stride \(dim\[1\].stride\) is 5'):
        ros.matrix_from_msg(msg, (6, 6))


def test_latencies_are_read_while_another_thread_adds_to_them():
    """The tracker's worker adds features latencies while the status timer reads them."""
    import sys
    import threading
    latencies = Latencies()
    assert latencies.values('x') == {'x_median': 'nan', 'x_p99': 'nan'}
    for _ in range(2000):
        latencies.add(0.010)
    stop = threading.Event()

    def add():
        while not stop.is_set():
            latencies.add(0.020)
    switch = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # switch threads as often as the interpreter can
    worker = threading.Thread(target=add)
    worker.start()
    try:
        figures = [latencies.values('x') for _ in range(300)]
    finally:
        stop.set()
        worker.join()
        sys.setswitchinterval(switch)
    assert all(10.0 <= float(f['x_median']) <= 20.0 for f in figures)
    assert latencies.values('x', 3) == {'x_median': '20.000', 'x_p99': '20.000'}
