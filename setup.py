"""ament_python package definition: console scripts and the share/ data that ros2 run needs."""

from glob import glob
import os

from setuptools import find_packages, setup

package_name = 'vcs_ibvs'
share = os.path.join('share', package_name)


def bag_data_files():
    """Install every rosbag2 folder under bags/ as share/vcs_ibvs/bags/<name>."""
    entries = []
    for folder in sorted(glob('bags/*/')):
        files = sorted(p for p in glob(os.path.join(folder, '*')) if os.path.isfile(p))
        if files:
            entries.append((os.path.join(share, os.path.normpath(folder)), files))
    return entries


setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        (share, ['package.xml']),
        (os.path.join(share, 'config'), glob('config/*.yaml') + glob('config/*.json') +
         glob('config/*.xml')),
        (os.path.join(share, 'config', 'sros2'), glob('config/sros2/*.xml')),
        (os.path.join(share, 'launch'), glob('launch/*.launch.py')),
    ] + bag_data_files(),
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='vcs_ibvs developers',
    maintainer_email='vcs-ibvs@example.com',
    description='Stereo 6D IBVS with the virtual composite camera model (rclpy).',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'stereo_tracker = vcs_ibvs.nodes.stereo_tracker:main',
            'virtual_composite = vcs_ibvs.nodes.virtual_composite:main',
            'vcs_ibvs_perception = vcs_ibvs.nodes.perception:main',
            'sim_arm = vcs_ibvs.nodes.sim_arm:main',
            'ur_controller_sim = vcs_ibvs.ur_standin.ur_controller_sim:main',
            'bag_play = vcs_ibvs.nodes.bag_play:main',
            'bag_record = vcs_ibvs.nodes.bag_record:main',
            'bag_info = vcs_ibvs.nodes.bag_info:main',
            'bag_reindex = vcs_ibvs.nodes.bag_reindex:main',
            'bag_process = vcs_ibvs.nodes.bag_process:main',
            'vcs_ibvs_demo = vcs_ibvs.demos.demo:main',
            'vcs_ibvs_sim = vcs_ibvs.nodes.sim_bringup:main',
            'ur_driver = vcs_ibvs.nodes.ur_driver:main',
            'stereo_camera_sim = vcs_ibvs.nodes.stereo_camera_sim:main',
            'visual_servo_controller = vcs_ibvs.nodes.visual_servo_controller:main',
            'vcs_ibvs_calibrate = vcs_ibvs.calibration.cli:main',
            'vcs_ibvs_monitor = vcs_ibvs.nodes.monitor:main',
            'vcs_ibvs_study = vcs_ibvs.studies.study.runner:main',
            'vcs_ibvs_foxglove = vcs_ibvs.nodes.foxglove_view:main',
            'rviz_scene = vcs_ibvs.nodes.rviz_scene:main',
        ],
    },
)
