"""
Console script ``vcs_ibvs_sim``: the whole simulated loop in one process, from one YAML file.

Composes ``sim_arm``, ``stereo_camera_sim``, ``stereo_tracker``, ``virtual_composite`` and
``visual_servo_controller`` on one multi-threaded executor (the nodes talk over their real
topics; OpenCV releases the GIL, so rendering and tracking use both cores). The file is a
ROS 2 parameter file (``<node name>: ros__parameters: {...}``, default
``config/sim_bringup.yaml``), the same one the launch files pass, so both bring up the same
system. Prints progress once a second (state; the visual position and rotation errors the
controller measured beside the true ones from the camera simulator's ground truth; the
condition number; the reason when it says more than the state) and optionally records
topics into an MCAP bag.

``vcs_ibvs_sim [--config FILE] [--mode velocity|torque] [--law L] [--target-motion M]
[--ur-ros2-driver] [--seconds S] [--record BAG] [--record-images] [--quiet]``; Ctrl-C stops it
cleanly (zero command sent, bag closed).
"""

import os
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ShutdownException, SingleThreadedExecutor, TimeoutException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.time import Time
from rclpy.time_source import TimeSource
from rosgraph_msgs.msg import Clock
from vcs_ibvs import stopping, topics
from vcs_ibvs.arm.scene import load_scene
from vcs_ibvs.cli import ArgumentParser, checked, number
from vcs_ibvs.core.rig import load_yaml
from vcs_ibvs.core.visual_laws import LAWS
from vcs_ibvs.io import ros
from vcs_ibvs.nodes.bag_record import BagRecorder
from vcs_ibvs.nodes.common import EXIT_REFUSED, init, refusal_line
from vcs_ibvs.nodes.parameters import warn_undeclared
from vcs_ibvs.nodes.sim_arm import SimArmNode
from vcs_ibvs.nodes.stereo_camera_sim import StereoCameraSimNode, target_motion
from vcs_ibvs.nodes.stereo_tracker import StereoTrackerNode
from vcs_ibvs.nodes.virtual_composite import VirtualCompositeNode
from vcs_ibvs.nodes.visual_servo_controller import VisualServoControllerNode
from vcs_ibvs.resources import config_path
from vcs_ibvs.sim.true_errors import norms, TrueErrors

NODES = {'sim_arm': SimArmNode, 'stereo_camera_sim': StereoCameraSimNode,
         'stereo_tracker': StereoTrackerNode, 'virtual_composite': VirtualCompositeNode,
         'visual_servo_controller': VisualServoControllerNode}
RECORDED = [topics.JOINT_STATES, topics.JOINT_REFERENCE, topics.VELOCITY_COMMANDS,
            topics.EFFORT_COMMANDS, topics.SCALED_JOINT_TRAJECTORY, topics.SPEED_SCALING,
            topics.SIM_ARM_STATUS, topics.UR_DRIVER_STATUS,
            topics.features('end_effector'), topics.features('target'),
            topics.visual_pose('end_effector'), topics.visual_pose('target'),
            topics.jacobian('end_effector'), topics.ground_truth('end_effector'),
            topics.ground_truth('target'), topics.CONTROLLER_STATUS, topics.TRACKER_STATUS,
            topics.COMPOSITE_STATUS, topics.CAMERA_SIM_STATUS]
IMAGES = [topics.image('left'), topics.image('right'), topics.camera_info('left'),
          topics.camera_info('right')]


def _flatten(params, prefix=''):
    """Yield (dotted name, value) of a nested parameter dict."""
    for key, value in params.items():
        if isinstance(value, dict):
            yield from _flatten(value, f'{prefix}{key}.')
        else:
            yield f'{prefix}{key}', value


def load_parameters(path):
    """
    Return {node name: [Parameter]} of a ROS 2 parameter file for the bringup's nodes.

    Unknown node names are refused (a typo would otherwise silently keep the defaults).
    """
    data = load_yaml(path) or {}
    out = {name: [] for name in NODES}
    for name, block in data.items():
        key = name.lstrip('/')
        if key not in NODES:
            raise ValueError(f'{path}: unknown node {name!r} (known: {sorted(NODES)})')
        params = (block or {}).get('ros__parameters', {})
        out[key] = [Parameter(n, value=v) for n, v in _flatten(params)]
    return out


def _override(params, name, value):
    """Return ``params`` with ``name`` set to ``value`` (replacing any earlier value)."""
    return [p for p in params if p.name != name] + [Parameter(name, value=value)]


class Progress(Node):
    """
    Listen to the controller's status and the ground truth; print a line a second.

    The line puts the controller's measured error (``position_error_px``,
    ``orientation_error_deg`` of its status) beside the true one (the camera simulator's
    ``/vcs/ground_truth/*`` through ``scene``'s composite camera with ``offset_px``; ``-``
    while there is none).
    """

    def __init__(self, scene=None, offset_px=None, **kwargs):
        super().__init__('vcs_ibvs_sim_progress', **kwargs)
        self.status = None
        self.truth = {}
        self.true_errors = TrueErrors(scene or load_scene(), offset_px)
        self.create_subscription(DiagnosticArray, topics.CONTROLLER_STATUS,
                                 lambda m: setattr(self, 'status', m), 10)
        for role in ('end_effector', 'target'):
            self.create_subscription(PoseStamped, topics.ground_truth(role),
                                     lambda m, r=role: self.truth.__setitem__(r, m), 10)

    def values(self):
        """Return the key-value pairs of the controller's last status ({} before one)."""
        return {} if self.status is None else ros.diagnostic_values(self.status)

    def true_error(self):
        """Return (|dX_s| px, rotation deg) of the last ground truth (None before both)."""
        if len(self.truth) < 2:
            return None
        return norms(self.true_errors.visual({r: ros.pose_from_msg(m)
                                              for r, m in self.truth.items()}))

    def line(self, elapsed):
        """Return one progress line: state, measured and true errors, condition number."""
        v = self.values()
        if not v:
            return f'{elapsed:5.1f} s  waiting for the controller'
        true = self.true_error()
        px, deg = ('-', '-') if true is None else (f'{true[0]:.3f}', f'{true[1]:.3f}')
        state, reason = v.get('state', '?'), v.get('reason', '')
        text = (f'{elapsed:5.1f} s  {state:9s} |dX_s| measured '
                f"{v.get('position_error_px', '-'):>7s} px  true {px:>7s} px  angle measured "
                f"{v.get('orientation_error_deg', '-'):>6s} deg  true {deg:>6s} deg  cond "
                f"{v.get('condition', '-'):>5s}")
        return text + (f'  {reason}' if reason and reason != state else '')


class DrainingExecutor(SingleThreadedExecutor):
    """A single-threaded executor that can run what is ready now, and stop when idle."""

    def spin_ready(self, limit):
        """Run up to ``limit`` ready callbacks without waiting; return how many ran."""
        for n in range(limit):
            try:
                handler, _, _ = self.wait_for_ready_callbacks(timeout_sec=0.0)
            except (TimeoutException, ShutdownException):
                return n
            handler()
            if handler.exception() is not None:
                raise handler.exception()
        return limit


class Lockstep:
    """
    Drive every node's clock from one simulated clock, a step at a time.

    Each step advances ROS time by ``step_s`` on all the nodes' clocks (an rclpy
    :class:`TimeSource` with ROS time active, as ``use_sim_time`` would, without a /clock
    topic), then lets the executor run the callbacks that are ready (at most ``callbacks``;
    a message still in flight is taken a step later, like latency). Timers fire on
    simulated time, so the loop is correct however slow the machine is; how much slower
    than real time it runs is the real-time factor it reports. A node that works in a thread
    of its own (the tracker) offers ``wait_until_idle(timeout_s)``: each step waits for it
    after the callbacks, so that no simulated time passes while it works (its latency in
    simulated time would otherwise be the host's speed: 34 ms at a real-time factor of 0.75).
    """

    IDLE_TIMEOUT_S = 30.0

    def __init__(self, nodes, context, step_s=0.002, callbacks=50, start_ns=None):
        self.executor = DrainingExecutor(context=context)
        self.clock = TimeSource()
        self.clock.ros_time_is_active = True
        self.t_ns = time.time_ns() if start_ns is None else int(start_ns)
        self.t0_ns = self.t_ns
        self.step_ns = int(round(step_s * 1e9))
        self.callbacks = int(callbacks)
        self.nodes = list(nodes)
        self._set()
        for node in self.nodes:
            self.clock.attach_clock(node.get_clock())
            self.executor.add_node(node)

    @property
    def elapsed(self):
        """Return the simulated seconds since the start."""
        return (self.t_ns - self.t0_ns) * 1e-9

    def _set(self):
        self.clock.clock_callback(Clock(clock=Time(nanoseconds=self.t_ns).to_msg()))

    def step(self):
        """Advance one step and run what became ready (and what it started in a thread)."""
        self.t_ns += self.step_ns
        self._set()
        self.executor.spin_ready(self.callbacks)
        for node in self.nodes:
            wait = getattr(node, 'wait_until_idle', None)
            if wait is not None and not wait(self.IDLE_TIMEOUT_S):
                raise RuntimeError(f'{node.get_name()} still busy after '
                                   f'{self.IDLE_TIMEOUT_S:g} s of wall time')

    def run_for(self, seconds):
        """Step for ``seconds`` of simulated time."""
        for _ in range(int(round(seconds * 1e9 / self.step_ns))):
            self.step()

    def close(self):
        """Remove and destroy the loop's nodes, then shut its executor down."""
        for node in self.nodes:
            self.executor.remove_node(node)
            node.destroy_node()
        self.executor.shutdown()


def build(parameters, context, record=None, record_images=False):
    """Create the nodes (and a recorder) in ``context``; return (nodes, recorder, progress)."""
    # no parameter services: every service is a wait-set entry each executor pass has to
    # rebuild, and the parameters of this bringup are fixed by its file anyway
    nodes = [cls(context=context, parameter_overrides=parameters[name],
                 start_parameter_services=False) for name, cls in NODES.items()]
    for node in nodes:
        warn_undeclared(node)  # a misspelt key of the file
    recorder = None
    if record:
        recorder = BagRecorder(record, RECORDED + (IMAGES if record_images else []),
                               context=context, start_parameter_services=False)
    named = dict(zip(NODES, nodes))  # the true error of the camera's scene, controller's offset
    progress = Progress(named['stereo_camera_sim'].scene,
                        named['visual_servo_controller'].servo.settings.offset_px,
                        context=context, start_parameter_services=False)
    return nodes, recorder, progress


@stopping.claimed()
def main(argv=None):
    """Run the simulated loop until its end or Ctrl-C (one while it starts too); return 0."""
    parser = ArgumentParser(prog='vcs_ibvs_sim', description=__doc__.splitlines()[1])
    parser.add_argument('--config', default=None, help='parameter file (default: shipped '
                        'config/sim_bringup.yaml)')
    parser.add_argument('--mode', choices=('velocity', 'torque'), help='override the '
                        "joint loop's mode (sim_arm joint_loop_mode)")
    parser.add_argument('--law', choices=tuple(LAWS), help="override the visual loop's law "
                        '(visual_servo_controller law)')
    parser.add_argument('--target-motion', type=checked(target_motion),
                        help='override stereo_camera_sim target_motion')
    parser.add_argument('--ur-ros2-driver', action='store_true', help='the controller '
                        "commands sim_arm as it would the official UR ROS 2 driver's scaled "
                        'joint trajectory controller (visual_servo_controller output '
                        'joint_trajectory) instead of /vcs/joint_reference')
    parser.add_argument('--seconds', type=number(low=0.0), default=0.0, help='stop after this '
                        'many seconds (0: until Ctrl-C)')
    parser.add_argument('--record', help='record the loop into this bag folder (new)')
    parser.add_argument('--record-images', action='store_true', help='also record the '
                        'images (large)')
    parser.add_argument('--quiet', action='store_true', help='no progress lines')
    args = parser.parse_args(argv)
    if args.record and os.path.exists(args.record):
        parser.error(f'argument --record: {args.record} exists (give a new folder)')
    os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    try:
        params = load_parameters(args.config or config_path('sim_bringup.yaml'))
    except ValueError as exc:
        parser.exit(EXIT_REFUSED, refusal_line(exc, parser.prog) + '\n')
    if args.mode:
        params['sim_arm'] = _override(params['sim_arm'], 'joint_loop_mode', args.mode)
    if args.law:
        params['visual_servo_controller'] = _override(params['visual_servo_controller'], 'law',
                                                      args.law)
    if args.ur_ros2_driver:
        params['visual_servo_controller'] = _override(params['visual_servo_controller'],
                                                      'output', 'joint_trajectory')
    if args.target_motion:
        params['stereo_camera_sim'] = _override(params['stereo_camera_sim'], 'target_motion',
                                                args.target_motion)
    context = rclpy.Context()
    init(parser.prog, [], context)
    try:
        nodes, recorder, progress = build(params, context, args.record, args.record_images)
    except (ValueError, ParameterException) as exc:  # a setting of the file refused
        rclpy.try_shutdown(context=context)
        parser.exit(EXIT_REFUSED, refusal_line(exc, parser.prog) + '\n')
    everyone = nodes + [progress] + ([recorder] if recorder else [])
    loop = Lockstep(everyone, context)
    wall0, next_print = time.monotonic(), 1.0
    try:
        while not stopping.requested.is_set() and not (args.seconds and
                                                       loop.elapsed >= args.seconds):
            loop.step()
            if loop.elapsed >= next_print and not args.quiet:
                print(progress.line(loop.elapsed), flush=True)
                next_print += 1.0
    finally:
        nodes[-1].stop()  # the controller: a zero reference, then silence
        loop.run_for(0.05)  # the arm and the bag receive it
        wall = time.monotonic() - wall0
        if not args.quiet:
            print(f'{loop.elapsed:.1f} s simulated in {wall:.1f} s: real-time factor '
                  f'{loop.elapsed / wall:.2f}')
        loop.close()
        if recorder:
            recorder.close()
            print(f'recorded {recorder.recorded} messages to {args.record}')
        rclpy.try_shutdown(context=context)
    return 0


if __name__ == '__main__':
    sys.exit(main())
