"""
Write and read rosbag2 MCAP bags the way ROS 2 Jazzy's rosbag2 does, without rosbag2.

A bag is a folder ``name/`` holding ``name_0.mcap`` and, once closed, ``metadata.yaml``
(rosbag2 metadata version 9). The MCAP file has profile ``ros2``, one ``ros2msg`` schema per
message type (the ``.msg`` text with every nested definition appended, as rosbag2's
``LocalMessageDefinitionSource`` builds it), ``cdr`` channels whose metadata carries
``offered_qos_profiles`` and ``topic_type_hash``, chunk compression, a summary with statistics
and a ``rosbag2`` metadata record, so ``ros2 bag info``/``play``, the ``mcap`` tools and the
``rosbags`` library all read it.

Message definitions and type hashes come from the ``share/<pkg>/msg/`` files that the ROS
wheels (or a ROS install) put under the prefixes of ``AMENT_PREFIX_PATH`` and ``sys.prefix``.
rclpy is imported only when a message object is serialized or deserialized.

The parts, one concern each: ``definitions`` (message definitions, type hashes, classes),
``cdr`` (exact CDR sizes), ``qos`` (offered QoS profiles), ``metadata`` (metadata.yaml: layout,
mapping, checks), ``writer``, ``mcap_file`` (record-by-record reading of damaged files),
``reader`` and ``repair`` (reindex). This module names the public ones.
"""

from vcs_ibvs.io.bag.cdr import cdr_length, serialize
from vcs_ibvs.io.bag.definitions import (message_class, message_definition, normalize_type,
                                         share_prefixes, type_description_hash)
from vcs_ibvs.io.bag.metadata import (dump_yaml, METADATA_FILE, METADATA_VERSION, read_metadata,
                                      validate_metadata)
from vcs_ibvs.io.bag.qos import default_qos, INFINITE_DURATION, qos_profile
from vcs_ibvs.io.bag.reader import BagReader, info
from vcs_ibvs.io.bag.repair import reindex
from vcs_ibvs.io.bag.writer import BagWriter, DEFAULT_CHUNK_SIZE

__all__ = ['BagReader', 'BagWriter', 'cdr_length', 'DEFAULT_CHUNK_SIZE', 'default_qos',
           'dump_yaml', 'INFINITE_DURATION', 'info', 'message_class', 'message_definition',
           'METADATA_FILE', 'METADATA_VERSION', 'normalize_type', 'qos_profile', 'read_metadata',
           'reindex', 'serialize', 'share_prefixes', 'type_description_hash', 'validate_metadata']
