"""
The demo of ``make demo ROBOT=ur``: the same servoing, through ur_rtde and the UR stand-in.

Starts the UR controller stand-in (``ur_controller_sim``, its own process, at the scene's
initial joint positions), then ``ur_driver`` (ur_rtde to the stand-in), ``stereo_camera_sim``
(rendering the cell from the driver's joint states), the perception (``vcs_ibvs_perception``:
``stereo_tracker`` and ``virtual_composite`` in one process; ``--perception separate``: two)
and ``visual_servo_controller`` as separate processes in real time, each node with its block
of ``config/sim_bringup.yaml`` (``ur_driver``: its overrides), as ``launch/ur.launch.py`` does
on a real install. This process
prints progress once a second, records the run into ``<out>/bag``, stops everything after
``--seconds`` (the controller first: its zero reference reaches the robot) and prints the
summary table and plots like ``make demo`` (default ``<out>``: a new
``runs/demo_ur/<YYYYmmdd-HHMMSS>``, linked as ``runs/demo_ur/latest``). The cascade as on a
real cell: the visual loop in ``visual_servo_controller``, the joint loop of eq. (17) in
``ur_driver``'s RTDE loop (``--mode``: velocity, speedJ of the reference; torque,
directTorque, which needs ``--version 5.26.0``).
"""

import argparse
import json
import math
import os
import re
import statistics
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
import rclpy
from rclpy.executors import SingleThreadedExecutor
from std_srvs.srv import SetBool, Trigger
from vcs_ibvs import topics
from vcs_ibvs.arm.scene import load_scene
from vcs_ibvs.cli import ArgumentParser, checked, niceness, number
from vcs_ibvs.core.visual_laws import LAWS
from vcs_ibvs.demos import machine_speed, run_report
from vcs_ibvs.demos.cpu_load import start_load, stop_load
from vcs_ibvs.io import dds_profile, ros
from vcs_ibvs.nodes.bag_record import BagRecorder
from vcs_ibvs.nodes.executors import make_executor
from vcs_ibvs.nodes.processes import node_process, renice, stop, viewer_process, \
    wait_for
from vcs_ibvs.nodes.sim_bringup import Progress, RECORDED
from vcs_ibvs.resources import config_path
from vcs_ibvs.ur_standin.ur_controller_sim import build_parser as standin_parser, control, \
    spawn

NEEDED = ('/joint_states', '/vcs/visual_pose/end_effector', '/vcs/visual_pose/target',
          '/vcs/ground_truth/end_effector', '/vcs/ground_truth/target',
          '/vcs/controller/status')
# the topics 'image published to its first joint reference' reads the send times of
SEND_TIMED = [topics.ground_truth(role) for role in topics.ROLES] + [topics.JOINT_REFERENCE]
RUNS = os.path.join('runs', 'demo_ur')
LOAD = '--load'  # the name of --load's processes in the CPU figures
RECORDER_NICENESS = 10
STANDIN_NICENESS = 5
# the camera simulator beside the nodes, at their niceness (None: not reniced): behind them
# (5) it waited for them whenever the two cores were short, a wait a camera of its own
# hardware never has (docs/perception.md)
CAMERA_NICENESS = None
NODES = ('ur_driver', 'stereo_camera_sim', 'stereo_tracker', 'virtual_composite',
         'visual_servo_controller')
PERCEPTION = ('stereo_tracker', 'virtual_composite')  # vcs_ibvs_perception's two nodes


def cpu_seconds(named):
    """
    Return {name: CPU time (s, user + system)} of the processes ``named`` ({name: pid}).

    Every process counts to its nearest ancestor in ``named``, itself included (ur_driver's
    ur_rtde client to ur_driver, an unnamed child of this process to this one). Read from
    Linux's /proc (nan elsewhere); a process that ended meanwhile counts 0.
    """
    if not os.path.isdir('/proc/self'):
        return dict.fromkeys(named, math.nan)
    stats = {}
    for entry in os.listdir('/proc'):
        if not entry.isdigit():
            continue  # /proc/self, /proc/meminfo ...
        try:
            with open(f'/proc/{entry}/stat', encoding='ascii') as f:
                fields = f.read().rsplit(')', 1)[1].split()
        except (OSError, IndexError, ValueError):
            continue  # gone meanwhile
        # after the name: state, ppid (field 4), ..., utime (14), stime (15)
        stats[int(entry)] = (int(fields[1]), int(fields[11]) + int(fields[12]))
    names = {pid: name for name, pid in named.items()}
    ticks = dict.fromkeys(named, 0)
    for pid, (_, own) in stats.items():
        owner = pid
        while owner in stats and owner not in names:
            owner = stats[owner][0]
        if owner in names:
            ticks[names[owner]] += own
    return {name: n / os.sysconf('SC_CLK_TCK') for name, n in ticks.items()}


def call(executor, client, request, procs):
    """Call a service and return its response (spinning meanwhile)."""
    wait_for(executor, client.service_is_ready, 30.0, f'{client.srv_name} is not up', procs)
    future = client.call_async(request)
    wait_for(executor, future.done, 30.0, f'{client.srv_name} did not answer', procs)
    return future.result()


def parameter_override(text):
    """Check of an override item: ``NAME:=VALUE``, as after ``-p``."""
    if not re.fullmatch(r'[A-Za-z_][A-Za-z0-9_.]*:=.+', text):
        raise ValueError('NAME:=VALUE')


def build_parser():
    """Return the command-line parser."""
    parser = ArgumentParser(prog='ur_demo', description=__doc__.splitlines()[1])
    item = checked(parameter_override)
    run_report.add_output_arguments(parser, RUNS)
    parser.add_argument('--mode', choices=('velocity', 'torque'), default='velocity',
                        help="ur_driver's joint_loop_mode")
    parser.add_argument('--version', default='3.15.7', help='PolyScope version of the '
                        'stand-in (3.15.x: a CB3 UR5 at 125 Hz; 5.x an e-Series at 500 Hz; '
                        '5.26.0 for torque mode)')
    parser.add_argument('--host', default='127.0.0.2', help='loopback address of the stand-in')
    parser.add_argument('--seconds', type=number(above=0.0), default=15.0,
                        help='wall-clock seconds of servoing')
    parser.add_argument('--config', default=config_path('sim_bringup.yaml'),
                        help='parameter file')
    parser.add_argument('--image-transport', '--transport', dest='transport',
                        choices=('raw', 'compressed'), default='compressed',
                        help='images between stereo_camera_sim and stereo_tracker: JPEG 90, '
                        'or raw 300 KB images (as bag_process --image-transport)')
    parser.add_argument('--camera', nargs='*', type=item, default=['supersample:=2'],
                        help='stereo_camera_sim overrides (name:=value); the camera runs at '
                        'the rate of the parameter file (30 Hz), rendered at 2x supersampling')
    parser.add_argument('--controller', nargs='*', type=item,
                        default=['stale_timeout:=0.25', 'control_rate:=20.0'],
                        help='visual_servo_controller overrides (name:=value): images up to '
                        '0.25 s old, as seven processes on two shared cores delay some beyond '
                        'the default 0.1 s (holds then kept a loaded run from converging); '
                        "the visual loop at the camera's rate (it ticks on each pose; the "
                        'timer only when a pose is 50 ms late): the default 100 Hz ticks '
                        'cost 8-11 %% of a core more, for the same convergence')
    parser.add_argument('--driver', nargs='*', type=item, default=['watchdog_frequency:=2.0'],
                        help='ur_driver overrides (name:=value): a 0.5 s watchdog, as a '
                        'two-core machine running six real-time processes starves a thread '
                        'for longer than the default 0.1 s (rt_priority stays 0 here: on two '
                        'cores a SCHED_FIFO RTDE loop starved perception, images 320 ms old '
                        'instead of 150, and convergence slowed)')
    parser.add_argument('--executor', choices=('events', 'single', 'alternate'),
                        default='events', help="the nodes' rclpy executor (events: the nodes' "
                        'default; alternate: events in odd runs, single in even ones, to '
                        'compare them in one command)')
    parser.add_argument('--perception', choices=('composed', 'separate', 'alternate'),
                        default='composed', help='composed: stereo_tracker and '
                        'virtual_composite in one process (vcs_ibvs_perception), the features '
                        'handed on by a call; separate: a process each, the features over DDS; '
                        'alternate: composed in odd runs, separate in even ones')
    parser.add_argument('--fastdds-profile', choices=('shipped', 'defaults', 'alternate'),
                        help="the cell's Fast DDS profile: shipped "
                        '(config/fastdds_images.xml: room for raw images), Fast DDS '
                        'defaults, or alternate: shipped in odd runs, defaults in even ones; '
                        'a profiles file of your own in the environment wins (default: as '
                        'the environment says, the shipped one unless '
                        'VCS_IBVS_FASTDDS_PROFILE=0)')
    parser.add_argument('--load', type=number(low=0.0), default=0.0,
                        metavar='FRACTION', help='a calibrated CPU load beside the cell for '
                        'the whole run: busy FRACTION of every 10 ms (of one core; above 1, '
                        'ceil(FRACTION) processes, up to 2); 0: none')
    parser.add_argument('--standin-nice', type=number(low=-20, high=19, integer=True),
                        default=STANDIN_NICENESS, metavar='N', help="the stand-in's "
                        'niceness: the robot controller is its own hardware on a real cell; '
                        'here it shares the two cores, behind the nodes (5) or, to show what '
                        'a robot of its own would do, ahead of them (< 0, as root)')
    parser.add_argument('--camera-nice', type=number(low=-20, high=19, integer=True),
                        default=CAMERA_NICENESS, metavar='N', help="the camera simulator's "
                        'niceness: the cameras are their own hardware on a real cell, whose '
                        'images never wait for the nodes; here they share the two cores, '
                        "beside the nodes (default: the nodes' niceness); 5: behind them, "
                        'where the images waited for the nodes on a slow machine '
                        '(docs/perception.md)')
    parser.add_argument('--law', nargs='+', choices=tuple(LAWS), default=['composite_sosm'],
                        help="the visual loop's law (visual_servo_controller law); several: "
                        '--runs of each, in one table')
    parser.add_argument('--runs', type=number(low=1, integer=True), default=1,
                        help='repeat the run this many times (outputs in <out>/run_N) and '
                        'print a table of the figures of all')
    parser.add_argument('--foxglove', nargs='?', const=8765, metavar='PORT',
                        type=number(low=0, high=65535, integer=True),
                        help='serve the run live to Foxglove (vcs_ibvs_foxglove) on PORT, '
                        '8765 if none is given')
    parser.add_argument('--foxglove-nice', type=niceness, metavar='N|idle',
                        help="the viewer's --nice (default: its own)")
    return parser


def main(argv=None):
    """Run the demo ``--runs`` times; return the figures of each run."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.load > 2:
        parser.error(f'argument --load: must be a number <= 2 (two cores), got {args.load:g}')
    # the stand-in's own parser refuses a host or version it would refuse after start-up
    standin = standin_parser()
    standin.prog = parser.prog
    standin.parse_args(['--host', args.host, '--version', args.version])
    try:
        folder = run_report.output_folder(args.out, args.force, RUNS)
    except ValueError as exc:
        parser.error(str(exc))
    # this process's profile (its recorder sends no image) and, without --fastdds-profile,
    # the cell's: the processes inherit the environment
    try:
        dds_profile.use_shipped_profile()
    except ValueError as exc:
        parser.error(str(exc))
    run_report.announce(folder)
    os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    laws = [law for law in args.law for _ in range(args.runs)]
    outs = [folder] if len(laws) == 1 else [os.path.join(folder, f'run_{i + 1}')
                                            for i in range(len(laws))]
    results = []
    for i, (law, out) in enumerate(zip(laws, outs)):
        executor = (args.executor if args.executor != 'alternate' else
                    ('events', 'single')[i % 2])
        perception = (args.perception if args.perception != 'alternate' else
                      ('composed', 'separate')[i % 2])
        if args.fastdds_profile is not None:  # the summary's fastdds_profile says which
            dds_profile.select(args.fastdds_profile if args.fastdds_profile != 'alternate'
                               else ('shipped', 'defaults')[i % 2])
        measured = run(argparse.Namespace(**{**vars(args), 'law': law,
                                             'perception': perception}), out, executor)
        arguments = run_report.run_arguments(parser.prog, argv, args, out=out)
        results.append(run_report.finish(os.path.join(out, 'bag'), out, arguments, measured))
    if len(laws) == 1:
        return results
    print(runs_table(results, args))
    print(f'runs.json and run_1 ... run_{len(laws)} in {run_report.where(folder)}')
    with open(os.path.join(folder, 'runs.json'), 'w', encoding='utf-8') as f:
        json.dump(results, f, indent=2, default=lambda v: None)
    return results


RUN_COLUMNS = (('law', 'law', ''), ('executor', 'executor', ''),
               ('perception', 'perception', ''), ('fastdds_profile', 'Fast DDS profile', ''),
               ('converged_s', 'converged (s)', '.2f'),
               ('final_position_px', 'end (px)', '.3f'),
               ('final_orientation_deg', 'end (deg)', '.3f'),
               ('max_joint_speed', 'max joint speed (rad/s)', '.3f'),
               ('joint_loop_rate_hz', 'joint loop (Hz)', '.1f'),
               ('joint_loop_period_ms_median', 'period median (ms)', '.2f'),
               ('joint_loop_period_ms_p99', 'period p99 (ms)', '.2f'),
               ('joint_loop_period_ms_max', 'period max (ms)', '.1f'),
               ('step_reference_age_ms_max', 'reference age max (ms)', '.0f'),
               ('step_torque_step_max_max', 'torque step max (N m)', '.1f'),
               ('step_state_age_ms_p99', 'joint state age p99 (ms)', '.1f'),
               ('step_state_age_ms_max', 'joint state age max (ms)', '.1f'),
               ('step_compute_ms_p99', 'step wall p99 (ms)', '.2f'),
               ('step_compute_cpu_ms_p99', 'step CPU p99 (ms)', '.2f'),
               ('standin_torque_hold_ms_max', 'stand-in torque hold max (ms)', '.0f'),
               ('standin_late_ticks', 'stand-in late ticks', ''),
               ('visual_latency_ms_median', 'image to command median (ms)', '.0f'),
               ('visual_latency_ms_p99', 'image to command p99 (ms)', '.0f'),
               ('package_latency_ms_p99', 'image published to command p99 (ms)', '.0f'),
               ('visual_age_ms_p99', 'image age p99 (ms)', '.0f'),
               ('detection_rate', 'frames measured', '.3f'),
               ('cpu_percent', 'CPU (% of a core)', '.0f'),
               ('load_cpu_percent', 'load (% of a core)', '.0f'),
               ('joint_loop_fallback', 'fallback', ''),
               ('driver_fault', 'driver fault', ''),
               ('servoing_fraction', 'servoing share', '.2f'),
               ('controller_end', 'controller at the end', ''),
               ('load_average', 'load before', '.2f'),
               ('reference_cpu_ms', 'fixed work (ms of CPU)', '.1f'),
               ('steal_percent', 'steal (%)', '.1f'))


def runs_table(results, args):
    """Return a Markdown table of the runs' figures."""
    lines = [f'\n{len(results)} runs: --mode {args.mode} --version {args.version} --load '
             f'{args.load:g} --standin-nice {args.standin_nice} --camera-nice '
             f"{'(the nodes)' if args.camera_nice is None else args.camera_nice}",
             '| run | ' + ' | '.join(h for _, h, _ in RUN_COLUMNS) + ' |',
             '|---' * (len(RUN_COLUMNS) + 1) + '|']
    for i, r in enumerate(results):
        cells = [format(r[k], f) if isinstance(r.get(k), float) else str(r.get(k))
                 for k, _, f in RUN_COLUMNS]
        lines.append(f'| {i + 1} | ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines)


def cell_processes(perception, overrides):
    """
    Return [(module of vcs_ibvs.nodes, its -p overrides)] of the nodes after the driver.

    ``composed``: the perception nodes as one ``perception`` process, each override given to
    its node (``stereo_tracker:NAME:=VALUE``); ``separate``: a process each.
    """
    out = []
    for name in NODES[1:]:
        if perception == 'composed' and name in PERCEPTION:
            if name == PERCEPTION[0]:
                out.append(('perception', [f'{node}:{item}' for node in PERCEPTION
                                           for item in overrides.get(node, ())]))
            continue
        out.append((name, list(overrides.get(name, ()))))
    return out


def restore_niceness(niceness):
    """
    Return this process to ``niceness`` after a run's recording (True if it could).

    The next run's nodes are spawned from here and inherit it: without this a second run's
    cell ran at niceness 10 and later ones at 19, behind everything else on the machine.
    Lowering it needs CAP_SYS_NICE: without, a warning says the next runs are niced.
    """
    try:
        os.setpriority(os.PRIO_PROCESS, 0, niceness)
        return True
    except PermissionError:
        print(f'ur_demo: warning: cannot return to niceness {niceness} (no CAP_SYS_NICE): the '
              "next runs' nodes run at niceness "
              f'{os.getpriority(os.PRIO_PROCESS, 0)}', file=sys.stderr, flush=True)
        return False


def run(args, out, executor='events'):
    """
    Run the demo once into ``out`` (bag and processes; the report is the caller's).

    Returns the figures the bag cannot hold: ``executor``, ``cpu_percent`` (of one core: every
    process of the cell, this one included, over the servoing), ``load_cpu_percent`` (that of
    ``--load``'s processes, nan without), ``load_average`` (the machine's, 1 minute, just
    before servoing: what else was running), ``reference_cpu_ms`` (the machine's speed while
    servoing: :mod:`machine_speed`'s fixed work once a second, the median) and
    ``steal_percent`` (the host's steal while servoing).
    """
    bag = run_report.prepare(out)
    steps = os.path.abspath(os.path.join(out, 'joint_steps.csv'))
    overrides = {'ur_driver': [f'robot_ip:={args.host}', f'joint_loop_mode:={args.mode}',
                               f'step_log:={steps}', *args.driver],
                 'stereo_tracker': [f'image_transport:={args.transport}'],
                 'visual_servo_controller': ['start_enabled:=false', f'law:={args.law}',
                                             *args.controller],
                 'stereo_camera_sim': [f'image_transport:={args.transport}', 'jpeg_quality:=90',
                                       *args.camera]}
    context = rclpy.Context()
    rclpy.init(context=context)
    spinner = make_executor(executor, context=context)
    # the EventsExecutor calls no callback with message info: the send times of the ground
    # truth and the joint reference ('image published to command') are then recorded by the
    # recorder's companion on a SingleThreadedExecutor of its own (docs/perception.md)
    single = isinstance(spinner, SingleThreadedExecutor)
    recorder = BagRecorder(bag, RECORDED, context=context, publish_times=single,
                           timed_topics=() if single else SEND_TIMED)
    progress = Progress(context=context)
    driver = {}
    progress.create_subscription(DiagnosticArray, '/ur_driver/status',
                                 lambda m: driver.update(ros.diagnostic_values(m)), 10)
    spinner.add_node(recorder)
    spinner.add_node(progress)
    procs, standin = {}, None
    niceness = os.getpriority(os.PRIO_PROCESS, 0)  # the nodes' (inherited at their spawn)
    load = start_load(args.load)  # before the nodes: the whole run is under it
    try:
        # the heavy start-up of the Python nodes first, so that the driver's watchdog (which
        # a starved driver lets expire, as it should) does not fire while they import
        for name, options in cell_processes(args.perception, overrides):
            procs[name] = node_process(name, args.config, executor, *options)
        if args.camera_nice is not None:
            renice(procs['stereo_camera_sim'].pid, args.camera_nice)
        if args.foxglove is not None:  # the live view, for as long as the nodes run
            nice = [] if args.foxglove_nice is None else ['--nice', str(args.foxglove_nice)]
            procs['vcs_ibvs_foxglove'] = viewer_process(args.foxglove, '--transport',
                                                        args.transport, *nice)
        wait_for(spinner, lambda: progress.status is not None, 60.0,
                 'the controller did not come up', procs)
        q0 = ','.join(str(v) for v in load_scene().initial_positions)
        standin = spawn(args.host, '--version', args.version, '--q0', q0)
        # the stand-in is the robot's own controller (its own hardware on a real cell): here
        # it shares two cores with the nodes, behind them
        renice(standin.pid, args.standin_nice)
        print(f'ur_controller_sim on {args.host} (PolyScope {args.version}) ready', flush=True)
        # the file has no ur_driver block (a node refuses a file without its block): the
        # driver's settings are its overrides
        procs['ur_driver'] = node_process('ur_driver', None, executor, *overrides['ur_driver'])
        wait_for(spinner, lambda: driver.get('state') in ('running', 'program_stopped'), 60.0,
                 'ur_driver did not connect', procs)
        if driver['state'] != 'running':
            print(f"ur_driver: {driver['state']}; recovering", flush=True)
            call(spinner, progress.create_client(Trigger, '/ur_driver/recover'),
                 Trigger.Request(), procs)
        wait_for(spinner, lambda: all(t in recorder.subs for t in NEEDED), 30.0,
                 'the recorder did not hear every topic', procs)
        call(spinner, progress.create_client(SetBool, '/visual_servo_controller/enable'),
             SetBool.Request(data=True), procs)
        print('all nodes up, servoing enabled', flush=True)
        # recording and progress are not in the loop: leave the CPU to the nodes first (the
        # nodes, started before, keep their priority)
        os.nice(RECORDER_NICENESS)
        load_average = os.getloadavg()[0]
        named = {'ur_demo': os.getpid(), 'ur_controller_sim': standin.pid,
                 **{name: p.pid for name, p in procs.items()},
                 **{f'{LOAD} {k}': p.pid for k, p in enumerate(load)}}
        cpu0, machine0 = cpu_seconds(named), machine_speed.cpu_times()
        reference_ms = []  # the machine's speed while servoing: the fixed work once a second
        start = time.monotonic()
        next_print = start + 1.0
        while time.monotonic() - start < args.seconds:
            wait_for(spinner, lambda: time.monotonic() >= next_print, 5.0, 'clock', procs)
            print(progress.line(time.monotonic() - start), flush=True)
            reference_ms.append(machine_speed.reference_cpu_ms())  # 0.5 % of a core
            next_print += 1.0
        elapsed = time.monotonic() - start
        steal = machine_speed.steal_share(machine0, machine_speed.cpu_times())
        used = {name: (seconds - cpu0[name]) / elapsed * 100.0
                for name, seconds in cpu_seconds(named).items()}
        # the load's processes are this one's children: not the cell's
        load_cpu = sum(v for n, v in used.items() if n.startswith(LOAD)) if load else math.nan
        by_process = {n: v for n, v in used.items() if not n.startswith(LOAD)}
        cpu = sum(by_process.values())
        standin_state = control(args.host, 'state')
    finally:
        stop_load(load)
        if 'visual_servo_controller' in procs:  # its zero reference reaches the robot first
            stop(procs.pop('visual_servo_controller'))
        end = time.monotonic() + 0.3
        try:
            while time.monotonic() < end:
                spinner.spin_once(timeout_sec=0.02)
        except Exception as exc:  # the cell's processes are stopped all the same
            print(f'ur_demo: spinning after the run failed: {exc!r}', flush=True)
        for proc in procs.values():
            stop(proc)
        if standin is not None:
            stop(standin)
        recorder.close()
        spinner.shutdown()
        restore_niceness(niceness)
        for node in (recorder, progress):
            node.destroy_node()
        rclpy.try_shutdown(context=context)
    hold = standin_state['torque_hold']
    return {'executor': executor, 'perception': args.perception,
            'fastdds_profile': dds_profile.in_use(), 'cpu_percent': cpu,
            'cpu_by_process': ', '.join(f'{n} {v:.0f}' for n, v in
                                        sorted(by_process.items(), key=lambda i: -i[1])),
            'load_cpu_percent': load_cpu,
            'load_average': load_average,
            'reference_cpu_ms': statistics.median(reference_ms) if reference_ms else math.nan,
            'steal_percent': steal * 100.0,
            'standin_torque_hold_ms_max': hold['max_ticks'] * hold['tick_ms'],
            'standin_torque_holds_over_4ms': hold['over_2_ticks'],
            'standin_torque_commands': hold['commands'],
            'standin_late_ticks': standin_state['late_ticks']}


if __name__ == '__main__':
    main()
