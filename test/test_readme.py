"""The README documents what the package offers: core API names, console scripts, commands."""

import os
import re

import vcs_ibvs.core

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def readme():
    with open(os.path.join(ROOT, 'README.md'), encoding='utf-8') as f:
        return f.read()


def test_core_api_is_documented():
    text = readme()
    missing = [name for name in vcs_ibvs.core.__all__ if f'`{name}' not in text]
    assert not missing, f'core names missing from README: {missing}'


def test_console_scripts_are_documented():
    with open(os.path.join(ROOT, 'setup.py'), encoding='utf-8') as f:
        scripts = re.findall(r"'(\w+) = vcs_ibvs\.", f.read())
    text = readme()
    assert scripts and all(name in text for name in scripts)


def test_two_command_setup_is_documented():
    text = readme()
    assert 'make demo' in text and 'make test' in text and 'colcon build' in text


def test_node_parameters_topics_and_services_are_documented():
    from rclpy.parameter import Parameter
    from vcs_ibvs.nodes.inprocess import Harness
    from vcs_ibvs.nodes.stereo_tracker import StereoTrackerNode
    from vcs_ibvs.nodes.sim_arm import SimArmNode
    from vcs_ibvs.nodes.stereo_camera_sim import StereoCameraSimNode
    from vcs_ibvs.nodes.ur_driver import URDriverNode
    from vcs_ibvs.nodes.virtual_composite import VirtualCompositeNode
    from vcs_ibvs.nodes.visual_servo_controller import VisualServoControllerNode
    harness = Harness(
        lambda ctx, _: StereoTrackerNode(context=ctx),
        lambda ctx, _: StereoTrackerNode(context=ctx, parameter_overrides=[
            Parameter('image_transport', value='compressed')]),
        lambda ctx, _: VirtualCompositeNode(context=ctx, parameter_overrides=[
            Parameter('intrinsics_from_camera_info', value=True)]),
        lambda ctx, _: SimArmNode(context=ctx),
        lambda ctx, _: StereoCameraSimNode(context=ctx),
        lambda ctx, _: VisualServoControllerNode(context=ctx),
        lambda ctx, _: VisualServoControllerNode(context=ctx, parameter_overrides=[
            Parameter('mode', value='torque')]),
        lambda ctx, _: URDriverNode(context=ctx, parameter_overrides=[  # nothing listens there
            Parameter('robot_ip', value='127.0.0.58')]))
    text = readme()
    try:
        for node in harness.nodes:
            params = [p for p in node._parameters
                      if p not in ('use_sim_time', 'start_type_description_service')]
            topics = [e.topic_name for e in list(node.publishers) + list(node.subscriptions)
                      if not e.topic_name.startswith('/parameter_events')
                      and not e.topic_name.startswith('/rosout')]
            services = [node.resolve_service_name(v.srv_name) for v in node.services
                        if 'parameter' not in v.srv_name.rsplit('/', 1)[-1]
                        and not v.srv_name.endswith('/get_type_description')]
            missing = [p for p in params if f'`{p}`' not in text and f'`{p}`,' not in text]
            missing += [v for v in services if f'`{v}`' not in text]
            missing += [t for t in topics
                        if f'`{t}`' not in text and f'`{t.rsplit("/", 1)[0]}/<role>`' not in text]
            assert not missing, f'{node.get_name()}: undocumented {missing}'
    finally:
        harness.close()
