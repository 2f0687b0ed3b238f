"""The package's Fast DDS profile: when it is used, and that it has room for raw images."""

import xml.etree.ElementTree as ElementTree

import pytest
from vcs_ibvs.io import dds_profile
from vcs_ibvs.resources import config_path

pytestmark = pytest.mark.unit

NS = {'p': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}


def test_the_shipped_profile_is_set_when_the_environment_names_none():
    env = {}
    path = dds_profile.use_shipped_profile(env)
    assert path == config_path('fastdds_images.xml')
    assert env == {'FASTRTPS_DEFAULT_PROFILES_FILE': path}
    env = {'RMW_IMPLEMENTATION': 'rmw_fastrtps_cpp'}
    assert dds_profile.use_shipped_profile(env) == path


@pytest.mark.parametrize('env', [
    {'FASTRTPS_DEFAULT_PROFILES_FILE': '/cell/mine.xml'},
    {'FASTDDS_DEFAULT_PROFILES_FILE': '/cell/mine.xml'},
    {'RMW_IMPLEMENTATION': 'rmw_cyclonedds_cpp'},
    {'VCS_IBVS_FASTDDS_PROFILE': '0'},
])
def test_a_users_profile_another_rmw_or_the_opt_out_are_left_alone(env):
    before = dict(env)
    assert dds_profile.use_shipped_profile(env) == ''
    assert env == before


def test_a_wrong_opt_out_value_is_refused_naming_it():
    with pytest.raises(ValueError, match="VCS_IBVS_FASTDDS_PROFILE='no'"):
        dds_profile.use_shipped_profile({'VCS_IBVS_FASTDDS_PROFILE': 'no'})


def test_the_profile_is_the_default_transports_with_room_for_a_pair_of_bgr8_images():
    root = ElementTree.parse(config_path('fastdds_images.xml')).getroot()
    kinds = {d.find('p:transport_id', NS).text: d for d in root.iterfind(
        'p:transport_descriptors/p:transport_descriptor', NS)}
    assert sorted(d.find('p:type', NS).text for d in kinds.values()) == ['SHM', 'UDPv4']
    participant = root.find('p:participant', NS)
    assert participant.get('is_default_profile') == 'true'
    used = [t.text for t in participant.iterfind('p:rtps/p:userTransports/p:transport_id', NS)]
    assert sorted(used) == sorted(kinds)
    assert participant.find('p:rtps/p:useBuiltinTransports', NS).text == 'false'
    shm = next(d for d in kinds.values() if d.find('p:type', NS).text == 'SHM')
    segment = int(shm.find('p:segment_size', NS).text)
    bgr8_vga = 640 * 480 * 3
    assert segment >= 4 * bgr8_vga > 512 * 1024  # Fast DDS's own: 512 KiB


def test_select_switches_the_childrens_profile_and_keeps_a_users_own():
    env = {}
    dds_profile.use_shipped_profile(env)
    assert dds_profile.in_use(env) == 'shipped'
    assert dds_profile.select('defaults', env) == 'defaults'
    assert 'FASTRTPS_DEFAULT_PROFILES_FILE' not in env
    assert dds_profile.select('shipped', env) == 'shipped'
    mine = {'FASTDDS_DEFAULT_PROFILES_FILE': '/cell/mine.xml'}
    assert dds_profile.select('defaults', mine) == '/cell/mine.xml'
    assert dds_profile.select('shipped', mine) == '/cell/mine.xml'
    with pytest.raises(ValueError, match="'fast'"):
        dds_profile.select('fast', env)


def test_in_use_names_what_a_program_started_from_the_environment_reads():
    # viewer_cost's own process never sets the variable, but the cell's programs do: its
    # runs were recorded as 'defaults' while every node read the shipped profile
    assert dds_profile.in_use({}) == 'shipped'
    assert dds_profile.in_use({'VCS_IBVS_FASTDDS_PROFILE': '0'}) == 'defaults'
    assert dds_profile.in_use({'RMW_IMPLEMENTATION': 'rmw_cyclonedds_cpp'}) == 'defaults'
    assert dds_profile.in_use({'FASTDDS_DEFAULT_PROFILES_FILE': '/cell/mine.xml'}) == \
        '/cell/mine.xml'
