"""One tick's outputs for any sink: /clock, cloud, sphere markers, tank markers, pose, status.

A sink (the node's DDS publishers, a bag recorder, a Foxglove server) says which outputs it
wants and takes each message built for it; nothing is built that the sink does not want. Keys
are the output keys of bags.layout ('particles', 'tank/markers', '/clock', ...). Messages are
built through the injected msg_adapters.MessageTypes (rclpy or rosbags), so importing this
module imports no ROS package. Positions are in the world frame, stamps in the caller's time.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple, Protocol

import msg_adapters as ma

from . import outputs
from .simulator import Simulator

STATUS_NAME = 'water_tank_sim: simulation'
LEVELS = {'ok': 'OK', 'warn': 'WARN', 'error': 'ERROR'}  # Status.level -> the class constant


class Sink(Protocol):
    """Where a tick's outputs go."""

    def wants(self, key: str) -> bool:
        """Should output `key` be built now (someone subscribes, records or serves it)?"""

    def send(self, key: str, msg: Any) -> None:
        """Take one built message of output `key`."""


class Status(NamedTuple):
    """What the diagnostics status says: level 'ok', 'warn' or 'error', and a message."""

    level: str
    message: str


class TickPublisher:
    """Builds a tick's outputs for a sink; remembers the tank pose last sent (latched markers).

    Args:
        types: the message backend.
        hardware_id: the diagnostics status's hardware_id (who runs the simulation).
    """

    def __init__(self, types: ma.MessageTypes, hardware_id: str) -> None:
        self.types = types
        self.hardware_id = hardware_id
        self._clock = types.message_class('rosgraph_msgs/msg/Clock')
        self._array = types.message_class('diagnostic_msgs/msg/DiagnosticArray')
        self._status = types.message_class('diagnostic_msgs/msg/DiagnosticStatus')
        self._value = types.message_class('diagnostic_msgs/msg/KeyValue')
        self._last_pose: tuple[tuple[float, ...], tuple[float, ...]] | None = None

    def header(self, frame_id: str, stamp: Any) -> Any:
        """A std_msgs/Header of this backend."""
        return self.types.Header(frame_id=frame_id, stamp=stamp)

    def tick(self, sim: Simulator, sink: Sink, opts: dict[str, Any], fields: tuple[str, ...],
             header: Any, stepped: bool) -> None:
        """Send one tick's outputs that the sink wants, in this order: /clock (only after a
        step, with publish_clock), particles, particles/markers, tank/markers (only when the
        tank moved since the last time they were sent), tank/pose, tank/wrench (when the tick
        measured it: sim.measure_wrench), tank/gauges (water scenes with cfg.gauges).

        Args:
            sim: the simulator after the tick.
            sink: where the messages go.
            opts: node options (frame_id, tank_frame, publish_clock, color_mode, color_max).
            fields: the cloud's fields after x, y, z (node_params.parse_cloud_fields).
            header: the header of every message of this tick.
            stepped: the tick stepped the simulation (else it only applied inputs).
        """
        types = self.types
        if stepped and opts['publish_clock'] and sink.wants('/clock'):
            sink.send('/clock', self._clock(clock=header.stamp))
        if sink.wants('particles'):
            sink.send('particles', outputs.particle_cloud(
                types, header, sim, fields, opts['color_mode'], opts['color_max']))
        if sink.wants('particles/markers'):
            for m in outputs.particle_spheres(types, header, sim, opts['color_mode'],
                                              opts['color_max']):
                sink.send('particles/markers', m)
        pose_key = (tuple(sim.tank.position), tuple(sim.tank.orientation))
        if pose_key != self._last_pose and sink.wants('tank/markers'):
            self._last_pose = pose_key
            sink.send('tank/markers', outputs.tank_markers(types, header, sim))
        if sink.wants('tank/pose'):
            sink.send('tank/pose', outputs.tank_pose(types, header, sim))
        if sim.wrench is not None and sink.wants('tank/wrench'):
            in_tank = self.header(opts['tank_frame'], header.stamp)
            sink.send('tank/wrench', outputs.tank_wrench(types, in_tank, sim))
        if sim.cfg.gauges and sim.fluid is not None and sink.wants('tank/gauges'):
            sink.send('tank/gauges', outputs.gauge_array(types, header, sim))

    def diagnostics(self, sim: Simulator, sink: Sink, header: Callable[[], Any],
                    extra: dict[str, Any], judge: Callable[[dict[str, str]], Status]) -> bool:
        """Send the diagnostics if the sink wants them.

        Args:
            sim: the simulator (its measures are the status's values).
            sink: where the DiagnosticArray goes.
            header: makes the array's header (called only when it is sent).
            extra: values after the simulator's own (step time, rejections, recording, ...).
            judge: the status level and message from the values (key -> text).

        Returns:
            True if sent.
        """
        if not sink.wants('diagnostics'):
            return False
        values = outputs.diagnostic_values(sim, extra)
        level, message = judge(dict(values))
        status = self._status(
            level=getattr(self._status, LEVELS[level]), name=STATUS_NAME, message=message,
            hardware_id=self.hardware_id,
            values=[self._value(key=k, value=v) for k, v in values])
        sink.send('diagnostics', self._array(header=header(), status=[status]))
        return True


__all__ = ['LEVELS', 'STATUS_NAME', 'Sink', 'Status', 'TickPublisher']
