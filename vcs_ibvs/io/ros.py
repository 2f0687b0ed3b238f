"""
ROS message <-> numpy conversions for the nodes (no cv_bridge: numpy and OpenCV only).

The message conventions (features, visual poses, Jacobians, the joint reference and its
hold mark) are written down once, in :mod:`vcs_ibvs.topics`.
"""

import array

from builtin_interfaces.msg import Duration, Time
import cv2
from geometry_msgs.msg import Point32, PolygonStamped, PoseStamped
import numpy as np
from sensor_msgs.msg import CameraInfo, CompressedImage, Image
from std_msgs.msg import Float64MultiArray, Header, MultiArrayDimension
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
from vcs_ibvs import topics
from vcs_ibvs.core.rotations import matrix_from_quaternion, quaternion_from_matrix
from vcs_ibvs.core.validation import as_array

ENCODINGS = {'mono8': (np.uint8, 1), 'bgr8': (np.uint8, 3), 'rgb8': (np.uint8, 3),
             'mono16': (np.uint16, 1)}


def to_ns(stamp):
    """Return a builtin_interfaces/Time (or anything with sec/nanosec) as int nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def from_ns(ns):
    """Return int nanoseconds as a builtin_interfaces/Time."""
    ns = int(ns)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def image_to_array(msg):
    """Return a sensor_msgs/Image as a numpy array (H, W) or (H, W, 3) in BGR order."""
    if msg.encoding not in ENCODINGS:
        raise ValueError(f'unsupported image encoding {msg.encoding!r} (supported: '
                         f'{", ".join(ENCODINGS)})')
    dtype, channels = ENCODINGS[msg.encoding]
    row = msg.width * channels * np.dtype(dtype).itemsize
    if msg.step < row or len(msg.data) < msg.step * msg.height:
        raise ValueError(f'image data too short: {len(msg.data)} bytes for {msg.height} rows '
                         f'of step {msg.step} ({msg.width}x{msg.height} {msg.encoding})')
    buf = np.frombuffer(bytes(msg.data), np.uint8)[:msg.step * msg.height]
    arr = buf.reshape(msg.height, msg.step)[:, :row].copy().view(dtype)
    if msg.is_bigendian and np.dtype(dtype).itemsize > 1:
        arr = arr.byteswap()
    arr = arr.reshape(msg.height, msg.width, channels) if channels > 1 else arr
    return arr[..., ::-1].copy() if msg.encoding == 'rgb8' else arr


def compressed_to_array(msg):
    """Decode a sensor_msgs/CompressedImage (png or jpeg) into a numpy array."""
    if not len(msg.data):
        raise ValueError('compressed image has no data')
    arr = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_UNCHANGED)
    if arr is None:
        raise ValueError(f'cannot decode compressed image (format {msg.format!r}, '
                         f'{len(msg.data)} bytes)')
    return arr


def array_to_image(arr, stamp_ns, frame_id):
    """Return a mono8 or bgr8 sensor_msgs/Image of a uint8 array."""
    arr = np.ascontiguousarray(arr, np.uint8)
    encoding = 'mono8' if arr.ndim == 2 else 'bgr8'
    return Image(header=_header(stamp_ns, frame_id), height=arr.shape[0], width=arr.shape[1],
                 encoding=encoding, is_bigendian=0, step=arr.strides[0], data=arr.tobytes())


def array_to_compressed(arr, stamp_ns, frame_id, fmt='png', quality=None):
    """
    Return a sensor_msgs/CompressedImage (``png`` lossless or ``jpeg``) of a uint8 array.

    ``quality`` sets the JPEG quality (OpenCV's default when None). The format string is the
    one compressed_image_transport writes, e.g. ``mono8; jpeg compressed mono8``.
    """
    if fmt not in ('png', 'jpeg'):
        raise ValueError(f"compressed format must be 'png' or 'jpeg', not {fmt!r}")
    params = [] if quality is None else [cv2.IMWRITE_JPEG_QUALITY, int(quality)]
    ok, buf = cv2.imencode('.jpg' if fmt == 'jpeg' else '.png', np.asarray(arr, np.uint8),
                           params)
    if not ok:
        raise ValueError(f'cannot encode image as {fmt}')
    encoding = 'mono8' if np.ndim(arr) == 2 else 'bgr8'
    return CompressedImage(header=_header(stamp_ns, frame_id),
                           format=f'{encoding}; {fmt} compressed {encoding}', data=buf.tobytes())


def camera_info_msg(camera, stamp_ns, frame_id):
    """Return the sensor_msgs/CameraInfo of a :class:`PinholeCamera`."""
    d = camera.to_camera_info_dict()
    return CameraInfo(header=_header(stamp_ns, frame_id), height=d['height'], width=d['width'],
                      distortion_model=d['distortion_model'], d=list(d['d']), k=list(d['k']),
                      r=list(d['r']), p=list(d['p']))


def features_msg(stamp_ns, frame_id, corners_left, corners_right):
    """Return the PolygonStamped feature message: 4 left then 4 right undistorted corners."""
    pts = np.vstack([as_array(corners_left, (4, 2), 'corners_left'),
                     as_array(corners_right, (4, 2), 'corners_right')])
    # Point32 is float32 on the wire: the message holds what every subscriber gets, so that a
    # call in the same process (vcs_ibvs_perception) sees what a subscription would
    pts = pts.astype(np.float32)
    poly = PolygonStamped(header=_header(stamp_ns, frame_id))
    poly.polygon.points = [Point32(x=float(u), y=float(v), z=0.0) for u, v in pts]
    return poly


def features_from_msg(msg):
    """Return (corners_left, corners_right), (4, 2) each, of a feature message."""
    pts = msg.polygon.points
    if len(pts) != 8:
        raise ValueError(f'feature polygon must have 8 points (4 left, 4 right), got {len(pts)}')
    arr = as_array([[p.x, p.y] for p in pts], (8, 2), 'feature points')
    return arr[:4], arr[4:]


def pose_msg(stamp_ns, frame_id, position, rotation, near=None):
    """
    Return a PoseStamped with position X_s (pixels) and orientation R_s as a quaternion.

    ``near``: a quaternion (x, y, z, w) the orientation is kept in the hemisphere of (q or
    -q, the same rotation), e.g. the last message's, so that a stream of them does not flip
    sign where w crosses 0; without one, w >= 0.
    """
    msg = PoseStamped()  # filled in place: a Header built and replaced costs 5 us
    _stamp(msg.header, stamp_ns, frame_id)
    p = msg.pose.position
    p.x, p.y, p.z = as_array(position, (3,), 'position').tolist()
    q = quaternion_from_matrix(rotation).tolist()
    if near is not None and (q[0] * near[0] + q[1] * near[1] + q[2] * near[2]
                             + q[3] * near[3]) < 0.0:
        q = [-v for v in q]
    o = msg.pose.orientation
    o.x, o.y, o.z, o.w = q
    return msg


def pose_from_msg(msg):
    """Return (position (3,), rotation (3, 3)) of a visual pose message."""
    p, o = msg.pose.position, msg.pose.orientation
    return (as_array([p.x, p.y, p.z], (3,), 'pose position'),
            matrix_from_quaternion([o.x, o.y, o.z, o.w]))


def joint_state_arrays(msg, names, velocities=True):
    """
    Return (positions, velocities or None) of ``names`` from a JointState, mapped by name.

    Extra joints are ignored and any order is accepted; a missing name, a position (or, with
    ``velocities``, velocity) list shorter than the names, or a non-finite value raises
    ValueError naming the problem.
    """
    fields = [('position', msg.position)]
    if velocities:
        fields.append(('velocity', msg.velocity))
    out = _by_name('joint_states', msg.name, names, fields)
    return out[0], out[1] if velocities else None


def joint_reference_msg(names, stamp_ns, dq_r, ddq_r, hold=False):
    """
    Return the joint reference as a one-point trajectory_msgs/JointTrajectory.

    velocities = dq_r (rad/s), accelerations = ddq_r (rad/s^2), no positions, the stamp of the
    visual sample it was computed from, time_from_start 0; header.frame_id ``hold`` marks the
    visual loop's hold (its ramp to zero), on which eq. (17) does not adapt.
    """
    point = JointTrajectoryPoint(velocities=[float(v) for v in dq_r],
                                 accelerations=[float(v) for v in ddq_r])
    return JointTrajectory(header=_header(stamp_ns, topics.HOLD if hold else ''),
                           joint_names=list(names), points=[point])


def reference_is_hold(msg):
    """Return whether a joint reference is the visual loop's hold (no adaptation on it)."""
    return msg.header.frame_id == topics.HOLD


def joint_reference_from_msg(msg, names):
    """
    Return (stamp_ns, dq_r, ddq_r) of ``names`` from a joint reference, mapped by name.

    ValueError unless it has exactly one point with a finite velocity and acceleration for
    every name (extra joints are ignored).
    """
    if len(msg.points) != 1:
        raise ValueError(f'joint reference has {len(msg.points)} points, expected 1')
    point = msg.points[0]
    out = _by_name('joint reference', msg.joint_names, names,
                   [('velocity', point.velocities), ('acceleration', point.accelerations)])
    return to_ns(msg.header.stamp), out[0], out[1]


def trajectory_msg(names, stamp_ns, points):
    """
    Return a trajectory_msgs/JointTrajectory of ``points`` (core TrajectoryPoint) for ``names``.

    Positions and velocities per point, its time as time_from_start; ``stamp_ns``: the start
    (the joint state's stamp the points were computed from; 0: when it arrives).
    """
    out = JointTrajectory(header=_header(stamp_ns, ''), joint_names=list(names))
    for p in points:
        ns = int(round(p.time * 1e9))
        out.points.append(JointTrajectoryPoint(
            positions=[float(v) for v in p.positions],
            velocities=[float(v) for v in p.velocities],
            time_from_start=Duration(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)))
    return out


def trajectory_from_msg(msg, names):
    """
    Return (stamp_ns, times (n,), positions (n, 6), velocities, accelerations) by name.

    Velocities and accelerations are (n, 6) or None (absent on every point). ValueError, as
    the joint trajectory controller refuses it, unless the message names exactly ``names``
    and every point has positions (and velocities or accelerations on all points or none).
    """
    if sorted(msg.joint_names) != sorted(names):
        raise ValueError(f"trajectory joints {list(msg.joint_names)} are not the controller's "
                         f'{list(names)}')
    if not msg.points:
        raise ValueError('Empty trajectory received.')
    times, rows = [], {'position': [], 'velocity': [], 'acceleration': []}
    fields = {'position': 'positions', 'velocity': 'velocities', 'acceleration': 'accelerations'}
    given = {label: [bool(getattr(p, field)) for p in msg.points]
             for label, field in fields.items()}
    if not all(given['position']):
        raise ValueError('every trajectory point needs positions')
    for label in ('velocity', 'acceleration'):
        if any(given[label]) and not all(given[label]):
            raise ValueError(f'trajectory {label} values on some points only')
    for i, point in enumerate(msg.points):
        times.append(point.time_from_start.sec + point.time_from_start.nanosec * 1e-9)
        labels = [label for label in fields if given[label][i]]
        values = _by_name(f'trajectory point {i}', msg.joint_names, names,
                          [(label, getattr(point, fields[label])) for label in labels])
        for label, arr in zip(labels, values):
            rows[label].append(arr)
    return (to_ns(msg.header.stamp), np.array(times), np.array(rows['position']),
            np.array(rows['velocity']) if rows['velocity'] else None,
            np.array(rows['acceleration']) if rows['acceleration'] else None)


def _by_name(what, msg_names, names, fields):
    """
    Return [array of ``names``' values] for each (label, values) of ``fields``, by name.

    ValueError naming ``what`` for a missing name, a list shorter than the names or a
    non-finite value; extra names are ignored, any order is accepted.
    """
    index = {n: i for i, n in enumerate(msg_names)}
    missing = [n for n in names if n not in index]
    if missing:
        raise ValueError(f'{what} lacks {missing}')
    out = []
    for label, values in fields:
        if len(values) != len(msg_names):
            raise ValueError(f'{what} has {len(msg_names)} names but {len(values)} {label} '
                             'values')
        arr = np.array([values[index[n]] for n in names], float)
        if not np.all(np.isfinite(arr)):
            raise ValueError(f'{what} has a non-finite {label}')
        out.append(arr)
    return out


def diagnostic_values(msg):
    """Return {key: value} of the first status of a DiagnosticArray ({} if it has none)."""
    return {kv.key: kv.value for kv in msg.status[0].values} if msg.status else {}


def matrix_msg(matrix):
    """Return a Float64MultiArray of a 2-D matrix, row-major, with its layout filled."""
    M = np.asarray(matrix, float)
    if M.ndim != 2:
        raise ValueError(f'matrix must be 2-D, got shape {M.shape}')
    msg = Float64MultiArray()
    msg.data = array.array('d', M.tobytes())  # row-major; the setter checks no element
    rows, cols = M.shape
    msg.layout.dim = [MultiArrayDimension(label='rows', size=rows, stride=rows * cols),
                      MultiArrayDimension(label='cols', size=cols, stride=cols)]
    return msg


def matrix_from_msg(msg, shape=None):
    """Return the matrix of a Float64MultiArray from its layout (checked against ``shape``)."""
    dims = msg.layout.dim
    if len(dims) != 2:
        raise ValueError(f'matrix message needs a 2-D layout, got {len(dims)} dimensions')
    rows, cols = dims[0].size, dims[1].size
    if shape is not None and (rows, cols) != tuple(shape):
        raise ValueError(f'matrix is {rows}x{cols}, expected {shape[0]}x{shape[1]}')
    # element (i, j) is data[data_offset + dim[1].stride * i + j]; a stride of 0 (left
    # unfilled by many publishers) means contiguous rows
    step = dims[1].stride or cols
    if step < cols:
        raise ValueError(f'matrix row stride (dim[1].stride) is {step}, less than its {cols} '
                         'columns')
    data = np.asarray(msg.data, float)
    offset = msg.layout.data_offset
    need = step * (rows - 1) + cols if rows else 0
    if data.size < offset + need:
        raise ValueError(f'matrix layout needs {need} values from data_offset {offset}, data '
                         f'has {max(data.size - offset, 0)} from there ({data.size} in all)')
    index = offset + step * np.arange(rows)[:, None] + np.arange(cols)
    return as_array(data[index], (rows, cols), 'matrix')


def _header(stamp_ns, frame_id):
    return Header(stamp=from_ns(stamp_ns), frame_id=frame_id)


def _stamp(header, stamp_ns, frame_id):
    """Set a message's header in place."""
    ns = int(stamp_ns)
    header.stamp.sec, header.stamp.nanosec = divmod(ns, 1_000_000_000)
    header.frame_id = frame_id


def message_to_data(msg, longest=None):
    """
    Return any ROS message as plain data for YAML: dicts in field order, lists, numbers, str.

    Generic over ``get_fields_and_field_types()`` (rosidl_runtime_py's message_to_yaml is
    not in the venv). A sequence longer than ``longest`` (None: no limit) becomes the text
    ``'<N values>'``, as an image's pixels would fill the screen.
    """
    if hasattr(msg, 'get_fields_and_field_types'):
        return {name: message_to_data(getattr(msg, name), longest)
                for name in msg.get_fields_and_field_types()}
    if isinstance(msg, bytes) and len(msg) == 1:  # a byte field (DiagnosticStatus.level)
        return msg[0]
    if isinstance(msg, (bytes, bytearray, list, tuple, np.ndarray, array.array)):
        if longest is not None and len(msg) > longest:
            return f'<{len(msg)} values>'
        return [message_to_data(v, longest) for v in msg]
    return msg.item() if isinstance(msg, np.generic) else msg
