"""The recorder's bag metadata: rosbag2's for Jazzy, with the publishers' QoS profiles (no ROS
graph: the writer and the QoS conversion, read back with rosbags, PyYAML and mcap)."""
from __future__ import annotations

from pathlib import Path

from mcap.reader import make_reader
from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosDurability, QosReliability
from rosbags.rosbag2 import StoragePlugin
import yaml

from bhm_nodes.recordings.recording import typestore
from bhm_nodes.ros.common import OUTPUT_QOS
from bhm_nodes.ros.recorder import JazzyWriter, offered_qos

UNSET = {'sec': 0, 'nsec': 0}   # a profile's default durations (discovery reports infinite)


def test_offered_qos_profiles_and_ros_distro(tmp_path: Path) -> None:
    best_effort = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=7,
                             reliability=ReliabilityPolicy.BEST_EFFORT,
                             durability=DurabilityPolicy.VOLATILE,
                             deadline=Duration(seconds=1, nanoseconds=500))
    store = typestore()
    bag = tmp_path / 'bag'
    with JazzyWriter(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection('/b1/bhm/soc', 'std_msgs/msg/String', typestore=store,
                                     offered_qos_profiles=[offered_qos(OUTPUT_QOS),
                                                           offered_qos(best_effort)])
        writer.add_connection('/quiet', 'std_msgs/msg/String', typestore=store)
        msg = store.types['std_msgs/msg/String'](data='x')
        writer.write(conn, 1, store.serialize_cdr(msg, 'std_msgs/msg/String'))

    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['ros_distro'] == 'jazzy' and info['version'] == 9
    topics = {t['topic_metadata']['name']: t['topic_metadata']
              for t in info['topics_with_message_count']}
    # Version 9 (Jazzy) holds the profiles as a YAML list (version 8 had them as a string).
    first, second = topics['/b1/bhm/soc']['offered_qos_profiles']
    assert first == {'history': 'keep_last', 'depth': 50, 'reliability': 'reliable',
                     'durability': 'transient_local', 'deadline': UNSET,
                     'lifespan': UNSET, 'liveliness': 'system_default',
                     'liveliness_lease_duration': UNSET,
                     'avoid_ros_namespace_conventions': False}
    assert (second['reliability'], second['depth']) == ('best_effort', 7)
    assert second['deadline'] == {'sec': 1, 'nsec': 500}
    assert topics['/quiet']['offered_qos_profiles'] == []

    with AnyReader([bag], default_typestore=store) as reader:
        [qos_a, qos_b] = next(c for c in reader.connections
                              if c.topic == '/b1/bhm/soc').ext.offered_qos_profiles
    assert (qos_a.reliability, qos_a.durability) == (QosReliability.RELIABLE,
                                                     QosDurability.TRANSIENT_LOCAL)
    assert qos_b.reliability == QosReliability.BEST_EFFORT

    # The MCAP's own copy of the metadata (rosbag2 reads it when metadata.yaml is missing).
    with (bag / 'bag.mcap').open('rb') as handle:
        records = {m.name: m.metadata for m in make_reader(handle).iter_metadata()}
    embedded = yaml.safe_load(records['rosbag2']['serialized_metadata'])
    assert embedded['ros_distro'] == 'jazzy'
