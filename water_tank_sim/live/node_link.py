"""The Foxglove server of the rclpy node: its outputs, inputs, services and parameters."""

# Client inputs and service calls reach the node's own callbacks (the ones its DDS
# subscriptions and services use), on the executor thread: a guard condition wakes the executor
# when the SDK posted something, so validation, rejection counts and bag recording are the DDS
# path's own. Parameters set from Foxglove go through node.set_parameters, hence through the
# node's validating callback.

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from geometry_msgs.msg import Point, PoseStamped, Quaternion, Twist
from rclpy.parameter import Parameter as RosParameter
from rclpy.serialization import deserialize_message, serialize_message
from std_srvs.srv import Empty, SetBool, Trigger

from ..bags.layout import OUTPUTS, TOPIC_BY_KEY
from ..config import SPEC_BY_NAME, SPECS, coerce
from ..errors import ConfigError
from ..node_params import NODE_SPECS
from .inputs import INPUT_TOPICS, SERVICES, DecodeError, decode
from .server import LiveServer, LiveService, LiveTopic

ROS_CLASSES = {'geometry_msgs/msg/Quaternion': Quaternion, 'geometry_msgs/msg/Twist': Twist,
               'geometry_msgs/msg/PoseStamped': PoseStamped, 'geometry_msgs/msg/Point': Point}
SRV_CLASSES = {'std_srvs/srv/Empty': Empty, 'std_srvs/srv/SetBool': SetBool,
               'std_srvs/srv/Trigger': Trigger}
NODE_SPEC_BY_NAME = {s.name: s for s in NODE_SPECS}
LATCHED = frozenset({'tank/markers'})


class NodeLink:
    """The node's side of its LiveServer (LiveHandlers), plus what the tick asks of it."""

    def __init__(self, node: Any) -> None:
        self.node = node
        self._callbacks = {'tank/orientation': node._on_orientation,
                           'tank/cmd_vel': node._on_cmd_vel,
                           'tank/pose_cmd': node._on_pose_cmd, 'spawn': node._on_spawn}
        self._services = {'reset': node._srv_reset, 'pause': node._srv_pause,
                          'step': node._srv_step, 'spawn_block': node._srv_spawn_block}
        outputs = [LiveTopic(t.key, node.resolve_topic_name(t.key), t.msgtype,
                             latched=t.key in LATCHED, on_demand=t.key == '/clock')
                   for t in OUTPUTS]
        inputs = [LiveTopic(k, node.resolve_topic_name(k), TOPIC_BY_KEY[k].msgtype)
                  for k in INPUT_TOPICS]
        services = [LiveService(node.resolve_service_name(name), srvtype,
                                lambda payload, name=name, srvtype=srvtype:
                                self._call_service(name, srvtype, payload))
                    for name, srvtype in SERVICES.items()]
        self._guard = node.create_guard_condition(self._drain)
        opts = node.node_opts
        self.server = LiveServer(
            opts['foxglove_host'], int(opts['foxglove_port']), outputs, inputs, services,
            self, serialize_message, wake=self._guard.trigger,
            name=f'water_tank_sim {node.get_fully_qualified_name()}')

    # ------------------------------------------------------------------ the tick's side
    def wants(self, key: str) -> bool:
        """Does a Foxglove client subscribe to output `key`?"""
        return self.server.wants(key)

    def take(self, key: str, msg: Any) -> Any:
        """CDR bytes of `msg` if a Foxglove client got them (publish those to DDS), else msg."""
        return self.server.take(key, msg)

    def close(self) -> None:
        """Stop the server."""
        if not self.server.close():
            import rclpy
            import rclpy.logging
            node = self.node
            log = (node.get_logger() if rclpy.ok(context=node.context)  # after Ctrl-C: no rosout
                   else rclpy.logging.get_logger(f'{node.get_name()}.foxglove'))
            log.warning('foxglove: a client that does not read kept the server from stopping '
                        'cleanly; leaving it')
        self.node.destroy_guard_condition(self._guard)

    def _drain(self) -> None:
        self.server.drain()

    # ------------------------------------------------------------------ LiveHandlers
    def on_input(self, key: str, encoding: str, data: bytes) -> None:
        try:
            msg = decode(self.node.types, lambda b, t: deserialize_message(b, ROS_CLASSES[t]),
                         key, encoding, data)
        except DecodeError as exc:
            self.reject(key, str(exc))
            return
        self._callbacks[key](msg)

    def reject(self, key: str, text: str) -> None:
        self.node._reject(INPUT_TOPICS[key][1], text)

    def warn(self, text: str) -> None:
        self.node._warn('foxglove', text)

    def _call_service(self, name: str, srvtype: str, payload: bytes) -> bytes:
        cls = SRV_CLASSES[srvtype]
        request = deserialize_message(payload, cls.Request)
        return serialize_message(self._services[name](request, cls.Response()))

    def get_parameters(self, names: Sequence[str]) -> list[tuple[str, Any]]:
        node = self.node
        names = list(names) or [s.name for s in (*SPECS, *NODE_SPECS)]
        return [(n, node.get_parameter(n).value) for n in names if node.has_parameter(n)]

    def set_parameters(self, values: Sequence[tuple[str, Any]]) -> list[tuple[str, Any]]:
        node = self.node
        for name, value in values:
            spec = SPEC_BY_NAME.get(name) or NODE_SPEC_BY_NAME.get(name)
            if spec is None or not spec.live:
                self.warn(f'foxglove: parameter {name!r} is not live (changing it resets the '
                          f'simulation); set it with the ROS parameter service or at start')
                continue
            try:
                v = coerce(spec, value)
            except ConfigError as exc:
                node.rejected['parameter'] += 1
                self.warn(f'foxglove: {exc}')
                continue
            result = node.set_parameters([RosParameter(name, value=list(v)
                                                       if isinstance(v, tuple) else v)])[0]
            if not result.successful:
                self.warn(f'foxglove: {name} not set: {result.reason}')
        return self.get_parameters([n for n, _ in values])


def start_for_node(node: Any) -> NodeLink | None:
    """Start the node's Foxglove server; on failure log why and return None (no server)."""
    opts = node.node_opts
    try:
        link = NodeLink(node)
    except Exception as exc:  # noqa: BLE001 - e.g. the port is taken: say it, simulate on
        node.get_logger().error(f'foxglove: cannot serve on {opts["foxglove_host"]}:'
                                f'{opts["foxglove_port"]}: {exc}; running without it')
        return None
    node.get_logger().info(f'foxglove: serving on ws://{opts["foxglove_host"]}:'
                           f'{link.server.port} (Foxglove: Open connection -> Foxglove '
                           f'WebSocket)')
    return link


__all__ = ['NodeLink', 'start_for_node']
