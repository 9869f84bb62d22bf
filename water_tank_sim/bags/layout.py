"""What a water_tank_sim bag holds: topic names, message types and offered QoS profiles."""

# One table for the node recorder, the headless recorder, replay and re-simulation. Topic keys
# are the names the node uses (relative, absolute, or `~/` private); `qualify` turns them into
# the fully qualified names written to the bag (`/particles`, `/tank1/particles`,
# `/tank1/water_tank_sim/events`). The QoS profiles are the ones the node offers (node.py
# qos_default / qos_latched / qos_clock / qos_input; test_bags_record checks they agree).

from __future__ import annotations

from dataclasses import dataclass

from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness, QosReliability,
                                QosTime)

NODE_NAME = 'water_tank_sim'
FORMAT = 'water_tank_sim.bag/4'  # version of the events / config payloads
# Format 3: the same payloads, recorded before flip's transfers were parallel (P2G sums each
# face's terms in another order now: flip's runs cannot be re-simulated bit for bit; pbf's,
# clavet's and the balls' can). Format 2: as 3, and balls had no spin (their runs cannot be
# re-simulated today either). Format 1: as 2, and the water scenes were named for pbf
# (scenes.water.BAG1_NAMES).
FORMAT_3 = 'water_tank_sim.bag/3'
FORMAT_2 = 'water_tank_sim.bag/2'
FORMAT_1 = 'water_tank_sim.bag/1'
CUSTOM_DATA_KEY = 'water_tank_sim.config'  # metadata.yaml custom_data key of the config JSON
# RMW_DURATION_INFINITE as ros2 bag writes it (deadline, lifespan, lease duration).
INFINITE = QosTime(sec=9223372036, nsec=854775807)


@dataclass(frozen=True)
class QosSpec:
    """A QoS profile as plain data (no rclpy import).

    Attributes:
        reliability: 'reliable' or 'best_effort'.
        durability: 'volatile' or 'transient_local'.
        depth: KEEP_LAST history depth.
    """

    reliability: str
    durability: str
    depth: int

    def to_rosbags(self) -> Qos:
        """The profile as rosbags writes it to metadata.yaml and the storage files."""
        return Qos(
            history=QosHistory.KEEP_LAST, depth=self.depth,
            reliability=QosReliability[self.reliability.upper()],
            durability=QosDurability[self.durability.upper()],
            deadline=INFINITE, lifespan=INFINITE, liveliness=QosLiveliness.AUTOMATIC,
            liveliness_lease_duration=INFINITE, avoid_ros_namespace_conventions=False)


QOS_DEFAULT = QosSpec('reliable', 'volatile', 2)
QOS_LATCHED = QosSpec('reliable', 'transient_local', 1)
QOS_CLOCK = QosSpec('best_effort', 'volatile', 1)
QOS_INPUT = QosSpec('reliable', 'volatile', 100)
QOS_EVENTS = QosSpec('reliable', 'volatile', 100)


@dataclass(frozen=True)
class TopicSpec:
    """One topic of a bag.

    Attributes:
        key: the name as the node uses it ('particles', '/clock', '~/events').
        msgtype: ROS 2 type name ('sensor_msgs/msg/PointCloud2').
        qos: the offered QoS profile.
        role: 'output' (the node publishes it), 'input' (the node received it) or 'record'
            (written by the recorder: events log, configuration).
    """

    key: str
    msgtype: str
    qos: QosSpec
    role: str


OUTPUTS = (
    TopicSpec('particles', 'sensor_msgs/msg/PointCloud2', QOS_DEFAULT, 'output'),
    TopicSpec('tank/markers', 'visualization_msgs/msg/MarkerArray', QOS_LATCHED, 'output'),
    TopicSpec('particles/markers', 'visualization_msgs/msg/Marker', QOS_DEFAULT, 'output'),
    TopicSpec('tank/pose', 'geometry_msgs/msg/PoseStamped', QOS_DEFAULT, 'output'),
    TopicSpec('tank/wrench', 'geometry_msgs/msg/WrenchStamped', QOS_DEFAULT, 'output'),
    TopicSpec('tank/gauges', 'std_msgs/msg/Float64MultiArray', QOS_DEFAULT, 'output'),
    TopicSpec('diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', QOS_DEFAULT, 'output'),
    TopicSpec('/clock', 'rosgraph_msgs/msg/Clock', QOS_CLOCK, 'output'),
)
INPUTS = (
    TopicSpec('tank/orientation', 'geometry_msgs/msg/Quaternion', QOS_INPUT, 'input'),
    TopicSpec('tank/cmd_vel', 'geometry_msgs/msg/Twist', QOS_INPUT, 'input'),
    TopicSpec('tank/pose_cmd', 'geometry_msgs/msg/PoseStamped', QOS_INPUT, 'input'),
    TopicSpec('spawn', 'geometry_msgs/msg/Point', QOS_INPUT, 'input'),
    TopicSpec('spawn_cloud', 'sensor_msgs/msg/PointCloud2', QOS_INPUT, 'input'),
)
EVENTS = TopicSpec('~/events', 'std_msgs/msg/String', QOS_EVENTS, 'record')
CONFIG = TopicSpec('~/config', 'std_msgs/msg/String', QOS_LATCHED, 'record')
TOPICS: tuple[TopicSpec, ...] = (*OUTPUTS, *INPUTS, EVENTS, CONFIG)
TOPIC_BY_KEY = {t.key: t for t in TOPICS}

# Input topic key -> event kind (services and parameters have kinds of their own).
INPUT_KINDS = {'tank/orientation': 'orientation', 'tank/cmd_vel': 'cmd_vel',
               'tank/pose_cmd': 'pose_cmd', 'spawn': 'spawn', 'spawn_cloud': 'spawn_cloud'}
KIND_TOPIC = {v: k for k, v in INPUT_KINDS.items()}
# Event kinds without a message of their own.
SERVICE_KINDS = ('spawn_block', 'reset', 'pause', 'step')
# Every kind of the events log:
#   orientation, cmd_vel, pose_cmd, spawn, spawn_cloud: an input took effect; its message is the
#       event's `index`-th message on `topic`.
#   spawn_block, reset: a service request took effect.  pause: {"paused": bool}.
#   step: the `step` service stepped once while paused (information; the step is counted).
#   config: {"live": bool, "config": {...}}: new effective configuration (live: set_live).
#   options: {"node": {...}}: node options changed (cloud fields, colours, frame).
#   publish: the node published without stepping (paused, after inputs took effect); the next
#       output messages at this time show the state after the events before this one.
#   end: the recording was closed after `step` steps.
EVENT_KINDS = (*INPUT_KINDS.values(), *SERVICE_KINDS, 'config', 'options', 'publish', 'end')


def qualify(key: str, namespace: str = '/', node: str = NODE_NAME) -> str:
    """The fully qualified topic name of a key under a namespace.

    Args:
        key: relative ('particles'), absolute ('/clock') or private ('~/events').
        namespace: the node namespace ('/' or '/tank1').
        node: the node name (for private names).

    Returns:
        e.g. '/tank1/particles', '/clock', '/tank1/water_tank_sim/events'.
    """
    ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
    if key.startswith('/'):
        return key
    if key.startswith('~/'):
        return f'{ns}/{node}/{key[2:]}'
    return f'{ns}/{key}'


__all__ = ['CONFIG', 'CUSTOM_DATA_KEY', 'EVENTS', 'EVENT_KINDS', 'FORMAT', 'FORMAT_1', 'FORMAT_2',
           'FORMAT_3', 'INPUTS', 'INPUT_KINDS', 'KIND_TOPIC', 'NODE_NAME', 'OUTPUTS', 'QOS_CLOCK',
           'QOS_DEFAULT', 'QOS_EVENTS', 'QOS_INPUT', 'QOS_LATCHED', 'SERVICE_KINDS', 'TOPICS',
           'TOPIC_BY_KEY', 'QosSpec', 'TopicSpec', 'qualify']
