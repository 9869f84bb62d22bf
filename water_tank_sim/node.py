"""The rclpy node `water_tank_sim`: steps the simulator on a timer and talks to the ROS graph."""

# Callbacks (topics, services, parameters) only validate and queue; the timer's tick first takes
# every message and request still waiting in the middleware (the executor hands a callback one
# message per wait, so under overload a queue would otherwise drain one message a tick), then
# applies the queue in arrival order, steps the simulator by the fixed 1/rate_hz, publishes. A
# tick that overruns is not caught up (the real-time factor says so). Publishers nobody listens
# to cost no packing work. Bad input is refused with a throttled warning and counted in diagnostics.
# A parameter marked live in config.SPECS applies at the next tick; any other (scene, radius,
# tank size, ...) triggers a clean reset of the simulation with the new configuration.

from __future__ import annotations

import collections
import math
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import rclpy
from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Point, PoseStamped, Quaternion, Twist, WrenchStamped
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Empty, SetBool, Trigger
from visualization_msgs.msg import Marker, MarkerArray

import msg_adapters as ma

from . import heap, jitcache, live, realtime
from .commands import pose_target, spawn_cloud_arrays
from .config import SPEC_BY_NAME, SPECS, Config, ParamSpec, coerce, make_config
from .errors import ConfigError, InputError
from .node_params import NODE_SPECS, parse_cloud_fields
from .publish import Status, TickPublisher
from .simulator import Simulator, block_refusal
from .tickstats import TickStats

NODE_SPEC_BY_NAME = {s.name: s for s in NODE_SPECS}
# Each message or request of a kind is applied_<kind> or rejected_<kind> (step: rejected as
# step_not_paused, or step_cancelled when the simulation is unpaused before its tick); the
# cmd_vel_clamped, spawn_dropped and spawn_speed_clamped counts are outcomes of applied ones.
REJECT_KINDS = ('orientation', 'cmd_vel', 'cmd_vel_clamped', 'pose_cmd', 'spawn', 'spawn_cloud',
                'spawn_block', 'spawn_dropped', 'spawn_speed_clamped', 'parameter',
                'step_not_paused', 'step_cancelled')
APPLIED_KINDS = ('orientation', 'cmd_vel', 'pose_cmd', 'spawn', 'spawn_cloud', 'reset', 'pause',
                 'step', 'spawn_block')
# Frame parameters: a TF frame name (RViz2 and Foxglove drop messages with an empty one).
FRAME_PARAMS = ('frame_id', 'tank_frame')


def qos_default() -> QoSProfile:
    """Reliable, volatile, depth 2: what every stream here uses (matches RViz2 defaults)."""
    return QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def qos_input() -> QoSProfile:
    """Reliable, depth 100: a burst of commands between two ticks (or during a slow one) is
    queued, not dropped, so every input is applied or refused and counted."""
    return QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def qos_services() -> QoSProfile:
    """Reliable, depth 4096: a burst of requests waits in the middleware, and every tick takes
    all that are waiting (WaterTankNode._drain), so every one is answered."""
    return QoSProfile(depth=SERVICE_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


SERVICE_DEPTH = 4096


def qos_latched() -> QoSProfile:
    """Reliable + transient local, depth 1: a viewer that starts later still gets it."""
    return QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def qos_clock() -> QoSProfile:
    """Best effort, depth 1, as /clock is published by ros2 bag and simulators."""
    return QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)


def _ros_value(spec: ParamSpec, value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


def _descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """Description and allowed values, as text: the ranges and types are checked by the
    node's own callback (config.coerce), not by rclpy, so every refusal is counted in
    `rejected_parameter` and logged with its reason (dynamic typing: 60 for a float is fine)."""
    desc = spec.description
    if spec.name == 'record':
        desc += ' (set at run time: stops the recording; a new path resets the simulation and ' \
                'records from t = 0)'
    elif not spec.live:
        desc += ' (changing it resets the simulation)'
    d = ParameterDescriptor(description=desc, dynamic_typing=True)
    if spec.kind is tuple:
        d.additional_constraints = (f'{spec.length} numbers, each {spec.range_text()}'
                                    if spec.length is not None else spec.range_text())
    else:
        d.additional_constraints = spec.range_text()
    return d


def check_frame(name: str, value: str) -> None:
    """Refuse a frame id that RViz2 and Foxglove cannot use: empty, or with spaces.

    Raises:
        ConfigError: with the reason.
    """
    if not value or value != value.strip() or ' ' in value:
        raise ConfigError(f'{name}={value!r}: a frame id must be a non-empty name without '
                          f'spaces (RViz2 and Foxglove drop messages with an empty frame)')


class NodeSink:
    """The node's publish.Sink: its DDS publishers, its recording and its Foxglove server."""

    # /clock goes out whenever publish_clock asks for it; tank/markers are latched, so they are
    # published whenever the tank moved, listeners or not.
    ALWAYS = frozenset({'/clock', 'tank/markers'})

    def __init__(self, node: WaterTankNode, publishers: dict[str, Any]) -> None:
        self.node = node
        self.publishers = publishers

    def wants(self, key: str) -> bool:
        """Does a subscriber, the recording or a Foxglove client want output `key`?"""
        node = self.node
        return key in self.ALWAYS or self.publishers[key].get_subscription_count() > 0 or (
            node.recorder is not None and node.recorder.wants(key)) or (
            node.foxglove is not None and node.foxglove.wants(key))

    def send(self, key: str, msg: Any) -> None:
        """Publish `msg` (one serialisation for DDS, Foxglove and the bag) and record it."""
        node = self.node
        if node.foxglove is not None:
            msg = node.foxglove.take(key, msg)  # CDR bytes if sent: one serialisation for all
        self.publishers[key].publish(msg)
        if node.recorder is not None:
            node.recorder.record_output(key, msg, node.sim)


class WaterTankNode(Node):
    """The water tank simulator on the ROS graph (see DESIGN.md for the interface)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('water_tank_sim', **kwargs)
        self.types = ma.rclpy_types()
        self._queue: collections.deque[Callable[[], None]] = collections.deque()
        self.rejected = {k: 0 for k in REJECT_KINDS}
        # Inputs and service requests that took effect, by kind (diagnostics applied_*):
        # with rejected_*, every input sent is one or the other.
        self.applied = {k: 0 for k in APPLIED_KINDS}
        self._warned: dict[str, tuple[float, int]] = {}
        self._declare_parameters()
        self.cfg = self._config_from_parameters()
        self.sim = Simulator(self.cfg)
        self.paused = False
        # What the last answered pause request asked for: `step` is accepted from its reply on,
        # before the tick that applies the pause.
        self._pause_wanted = False
        self._step_requests = 0
        self._pending_params: dict[str, Any] = {}
        self._tick_wall: collections.deque[tuple[float, float]] = collections.deque(maxlen=512)
        self._step_ms = 0.0
        self._last_status = time.monotonic()
        self.recorder = None
        self._record_error = ''  # why the last recording could not start ('' if none)

        self.pub_cloud = self.create_publisher(PointCloud2, 'particles', qos_default())
        self.pub_tank = self.create_publisher(MarkerArray, 'tank/markers', qos_latched())
        self.pub_spheres = self.create_publisher(Marker, 'particles/markers', qos_default())
        self.pub_pose = self.create_publisher(PoseStamped, 'tank/pose', qos_default())
        self.pub_wrench = self.create_publisher(WrenchStamped, 'tank/wrench', qos_default())
        self.pub_gauges = self.create_publisher(Float64MultiArray, 'tank/gauges', qos_default())
        self.pub_diag = self.create_publisher(DiagnosticArray, 'diagnostics', qos_default())
        self.pub_clock = self.create_publisher(Clock, '/clock', qos_clock())
        self.publisher = TickPublisher(self.types, self.get_fully_qualified_name())
        self.sink = NodeSink(self, {
            'particles': self.pub_cloud, 'tank/markers': self.pub_tank,
            'particles/markers': self.pub_spheres, 'tank/pose': self.pub_pose,
            'tank/wrench': self.pub_wrench, 'tank/gauges': self.pub_gauges,
            'diagnostics': self.pub_diag, '/clock': self.pub_clock})

        self._input_subs = [
            self.create_subscription(Quaternion, 'tank/orientation', self._on_orientation,
                                     qos_input()),
            self.create_subscription(Twist, 'tank/cmd_vel', self._on_cmd_vel, qos_input()),
            self.create_subscription(PoseStamped, 'tank/pose_cmd', self._on_pose_cmd,
                                     qos_input()),
            self.create_subscription(Point, 'spawn', self._on_spawn, qos_input()),
            self.create_subscription(PointCloud2, 'spawn_cloud', self._on_spawn_cloud,
                                     qos_input())]

        self._service_list = [
            self.create_service(Empty, 'reset', self._srv_reset, qos_profile=qos_services()),
            self.create_service(SetBool, 'pause', self._srv_pause, qos_profile=qos_services()),
            self.create_service(Trigger, 'step', self._srv_step, qos_profile=qos_services()),
            self.create_service(Trigger, 'spawn_block', self._srv_spawn_block,
                                qos_profile=qos_services())]

        self.add_pre_set_parameters_callback(self._count_rclpy_refusals)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.foxglove = live.attach(self)  # None unless foxglove_port is set
        self._start_recorder()
        self.timer = self.create_timer(self.cfg.dt, self._tick)
        notice = jitcache.cold_notice(self.sim.components)
        if notice:  # the first tick compiles: say so before it, once
            self.get_logger().info(notice)
        self.tick_stats = TickStats(self.timer.timer_period_ns)
        self.get_logger().info(
            f'scene {self.cfg.scene}: {self.sim.state.n} particles, components '
            f'{", ".join(self.sim.components)}; {self.cfg.rate_hz:g} Hz x '
            f'{self.cfg.substeps} substeps')

    # ------------------------------------------------------------------ parameters
    def _declare_parameters(self) -> None:
        scene_spec = SPEC_BY_NAME['scene']
        self.declare_parameter('scene', scene_spec.default, _descriptor(scene_spec))
        scene = self.get_parameter('scene').value
        try:
            base = make_config({'scene': scene})
        except ConfigError as exc:
            self.get_logger().error(f'{exc}; using {scene_spec.default}')
            base = make_config({})
            self.set_parameters([Parameter('scene', value=base.scene)])
        for spec in SPECS:
            if spec.name != 'scene':
                self.declare_parameter(spec.name, _ros_value(spec, getattr(base, spec.name)),
                                       _descriptor(spec))
        for spec in NODE_SPECS:
            self.declare_parameter(spec.name, _ros_value(spec, spec.default), _descriptor(spec))
        self.node_opts = {s.name: coerce(s, self.get_parameter(s.name).value) for s in NODE_SPECS}
        for name in FRAME_PARAMS:
            try:
                check_frame(name, self.node_opts[name])
            except ConfigError as exc:
                default = NODE_SPEC_BY_NAME[name].default
                self.get_logger().error(f'{exc}; using {default!r}')
                self.node_opts[name] = default
                self.set_parameters([Parameter(name, value=default)])
        self.cloud_fields = parse_cloud_fields(self.node_opts['cloud_fields'])

    def _config_from_parameters(self) -> Config:
        values = {s.name: self.get_parameter(s.name).value for s in SPECS}
        try:
            return make_config(values, apply_scene=False)
        except ConfigError as exc:
            self.get_logger().error(f'{exc}; falling back to the scene defaults')
            return make_config({'scene': values['scene']})

    def _count_rclpy_refusals(self, params: list[Parameter]) -> list[Parameter]:
        """Count (in rejected_parameter) and log what rclpy itself refuses before this node's
        checks run: an undeclared name, or a value of another type for a parameter rclpy types
        statically (use_sim_time). Returns the list unchanged."""
        for p in params:
            if not self.has_parameter(p.name):
                self._reject('parameter', f'parameter refused: {p.name!r} is not a parameter of '
                             f'this node (`water-tank scenes -v` lists them)')
                continue
            desc = self.describe_parameter(p.name)
            current = self.get_parameter(p.name).type_
            if (not desc.dynamic_typing and p.type_ != current
                    and current != Parameter.Type.NOT_SET):
                self._reject('parameter', f'parameter refused: {p.name}={p.value!r} is a '
                             f'{p.type_.name.lower()}, expected a {current.name.lower()}')
        return params

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        """Validate; queue what is valid for the next tick; refuse the rest with a reason."""
        changes: dict[str, Any] = {}
        node_changes: dict[str, Any] = {}
        try:
            for p in params:
                spec = SPEC_BY_NAME.get(p.name) or NODE_SPEC_BY_NAME.get(p.name)
                if spec is None:
                    continue  # e.g. use_sim_time
                value = coerce(spec, p.value)
                if p.name in SPEC_BY_NAME:
                    changes[p.name] = value
                else:
                    if p.name == 'cloud_fields':
                        parse_cloud_fields(value)
                    if p.name in FRAME_PARAMS:
                        check_frame(p.name, value)
                    if p.name == 'record':
                        self._check_record_path(value)
                    node_changes[p.name] = value
            if changes:
                values = self.cfg.as_dict()
                values.update(self._pending_params)
                values.update(changes)
                if 'scene' in changes and changes['scene'] != self.cfg.scene:
                    # A new scene starts from its own defaults plus what was explicitly set now.
                    values = {'scene': changes['scene'], **{k: v for k, v in changes.items()}}
                    cfg = make_config(values)
                else:
                    # Refuse what the current model cannot run stably (e.g. a stiffer fluid
                    # than max_substeps allows), with the reason.
                    cfg = make_config(values, apply_scene=False)
                    self.sim.check_stable(cfg)
                if {'block', 'max_particles', 'radius', 'tank_size', 'scene'} & set(changes):
                    refusal = block_refusal(cfg)
                    if refusal:
                        raise ConfigError(f'block={list(cfg.block)}: {refusal}')
        except (ConfigError, ValueError) as exc:
            self._reject('parameter', f'parameter refused: {exc}')
            return SetParametersResult(successful=False, reason=str(exc))
        if getattr(self, '_applying', False):
            return SetParametersResult(successful=True)
        self._pending_params.update(changes)
        for k, v in node_changes.items():
            self._queue.append(lambda k=k, v=v: self._apply_node_option(k, v))
        if changes:
            self._queue.append(self._apply_pending_params)
        return SetParametersResult(successful=True)

    def _apply_node_option(self, key: str, value: Any) -> None:
        self.node_opts[key] = value
        if key == 'cloud_fields':
            self.cloud_fields = parse_cloud_fields(value)
        elif key == 'record':
            self.close()  # the current bag is complete
            self._record_error = ''
            if value:
                # A bag holds a run from t = 0 (resim replays it on a fresh simulator).
                self.sim_reset()
                self._start_recorder()

    @staticmethod
    def _check_record_path(path: str) -> None:
        """Refuse a `record` path that cannot be a new bag (it exists, or its parent is not
        a writable directory)."""
        if not path:
            return
        p = Path(path).expanduser().absolute()
        if p.exists():
            raise ConfigError(f'record={path!r}: exists already; choose a new directory')
        parent = p.parent  # the first existing ancestor: the recorder creates the rest
        while not parent.exists() and parent != parent.parent:
            parent = parent.parent
        if not parent.is_dir() or not os.access(parent, os.W_OK):
            raise ConfigError(f'record={path!r}: {parent} is not a writable directory')

    def _apply_pending_params(self) -> None:
        changes, self._pending_params = self._pending_params, {}
        if not changes:
            return
        if 'scene' in changes and changes['scene'] != self.cfg.scene:
            cfg = make_config(changes)
        else:
            values = self.cfg.as_dict()
            values.update(changes)
            cfg = make_config(values, apply_scene=False)
        live = all(SPEC_BY_NAME[k].live for k in changes)
        if self.recorder is not None:
            self.recorder.record_config(cfg, live, self.sim)
        old = self.cfg
        try:
            if live:
                self.sim.set_live(cfg)  # leaves the old config in place if it raises
            else:
                self.sim = Simulator(cfg)  # built aside: a refused config changes nothing
                notice = jitcache.cold_notice(self.sim.components)
                if notice:
                    self.get_logger().info(notice)
        except ConfigError as exc:  # e.g. a scene that cannot run stably as configured
            self.rejected['parameter'] += 1
            self.get_logger().error(f'parameters not applied: {exc}')
            return
        self.cfg = cfg
        if live:
            self.get_logger().info(f'parameters applied live: {", ".join(sorted(changes))}')
        else:
            self._tick_wall.clear()  # sim time restarts at 0
            self.driver_reset_notice(changes)
            # Keep the ROS parameters in step with the effective configuration.
            self._applying = True
            try:
                self.set_parameters([Parameter(s.name, value=_ros_value(s, getattr(cfg, s.name)))
                                     for s in SPECS if getattr(cfg, s.name) != getattr(old, s.name)
                                     and s.name not in changes])
            finally:
                self._applying = False
            if cfg.dt != old.dt:
                self.timer.cancel()
                self.destroy_timer(self.timer)
                self.timer = self.create_timer(cfg.dt, self._tick)
                self.tick_stats = TickStats(self.timer.timer_period_ns)

    def driver_reset_notice(self, changes: dict[str, Any]) -> None:
        """Log a rebuild caused by non-live parameters."""
        self.get_logger().info(f'simulation reset for new {", ".join(sorted(changes))} '
                               f'(scene {self.cfg.scene}, {self.sim.state.n} particles)')

    # ------------------------------------------------------------------ inputs
    def _warn(self, kind: str, text: str) -> None:
        """A warning throttled per kind (1 s), saying how many were held back meanwhile."""
        now = time.monotonic()
        last, held = self._warned.get(kind, (-1e9, 0))
        if now - last >= 1.0:
            more = f' ({held} more since the last warning)' if held else ''
            self.get_logger().warning(text + more)
            self._warned[kind] = (now, 0)
        else:
            self._warned[kind] = (last, held + 1)

    def _reject(self, kind: str, text: str) -> None:
        self.rejected[kind] += 1
        self._warn(kind, text)

    def _on_orientation(self, msg: Quaternion) -> None:
        try:
            q, normalised = ma.quaternion_from_msg(msg, 'tank/orientation')
        except ma.InputError as exc:
            self._reject('orientation', str(exc))
            return
        if normalised:
            self._warn('normalised', 'tank/orientation: quaternion was not unit; normalised')
        self._enqueue('tank/orientation', msg, lambda: self.sim.driver.set_target_orientation(q))

    def _on_cmd_vel(self, msg: Twist) -> None:
        try:
            lin, ang = ma.twist_from_msg(msg, 'tank/cmd_vel')
        except ma.InputError as exc:
            self._reject('cmd_vel', str(exc))
            return
        limit = self.cfg.max_angular_speed
        rate = ma.safe_norm(ang)
        if rate > limit:
            self._reject('cmd_vel_clamped', f'tank/cmd_vel: angular speed {rate:.3g} rad/s is '
                         f'above max_angular_speed {limit:g}; clamped')
        vlim = self.cfg.max_linear_speed
        if ma.safe_norm(lin) > vlim:
            self._reject('cmd_vel_clamped', f'tank/cmd_vel: linear speed is above '
                         f'max_linear_speed {vlim:g}; clamped')
        self._enqueue('tank/cmd_vel', msg,
                      lambda: self.sim.driver.set_cmd_vel(lin, ang, self.sim.time))

    def _on_pose_cmd(self, msg: PoseStamped) -> None:
        try:
            pos, q, normalised = pose_target(msg, self.node_opts['frame_id'], self.sim.driver,
                                             self.cfg.max_travel)
        except InputError as exc:
            self._reject('pose_cmd', str(exc))
            return
        if normalised:
            self._warn('normalised', 'tank/pose_cmd: quaternion was not unit; normalised')

        def apply() -> bool:
            try:  # max_travel may have changed since the check
                self.sim.driver.set_target_pose(pos, q, self.sim.cfg.max_travel)
            except InputError as exc:
                self._reject('pose_cmd', str(exc))
                return False
            return True
        self._enqueue('tank/pose_cmd', msg, apply)

    def _on_spawn(self, msg: Point) -> None:
        try:
            centre = ma.point_from_msg(msg, 'spawn')
        except ma.InputError as exc:
            self._reject('spawn', str(exc))
            return
        self._enqueue('spawn', msg, lambda: self._report_spawn(self.sim.spawn_block(centre)))

    def _on_spawn_cloud(self, msg: PointCloud2) -> None:
        try:
            pos, vel = spawn_cloud_arrays(msg)
        except InputError as exc:
            self._reject('spawn_cloud', str(exc))
            return
        self._enqueue('spawn_cloud', msg, lambda: self._report_spawn(self.sim.spawn(pos, vel)))

    def _report_spawn(self, result: Any) -> None:
        text = result.message()
        self.rejected['spawn_speed_clamped'] += result.clamped_speed
        if result.dropped:
            self._reject('spawn_dropped', text)
        elif text:
            self._warn('spawn_clipped', text)

    def _srv_reset(self, request: Any, response: Any) -> Any:
        self._enqueue('reset', None, self.sim_reset)
        return response

    def _srv_pause(self, request: Any, response: Any) -> Any:
        want = bool(request.data)
        self._pause_wanted = want
        self._enqueue('pause', want, lambda: self._set_paused(want))
        response.success = True
        response.message = 'paused' if want else 'running'
        return response

    def _set_paused(self, paused: bool) -> None:
        self.paused = paused
        if not paused:  # steps asked for while paused do not wait for the next pause
            self.rejected['step_cancelled'] += self._step_requests
            self._step_requests = 0

    def _srv_step(self, request: Any, response: Any) -> Any:
        if not self._pause_wanted:
            self.rejected['step_not_paused'] += 1
            response.success = False
            response.message = 'step: the simulation is running; pause it first'
            return response
        self._step_requests += 1
        response.success = True
        response.message = 'one tick queued'
        return response

    def _srv_spawn_block(self, request: Any, response: Any) -> Any:
        plan = self.sim.block_plan()  # what the room there is now allows (no random draw)
        if plan.refused or plan.added == 0:
            self._reject('spawn_block', plan.message() or 'spawn_block: no room')
            response.success = False
            response.message = plan.message() or 'spawn_block: the tank has no room'
            return response
        self._enqueue('spawn_block', None,
                      lambda: self._report_spawn(self.sim.spawn_block()))
        response.success = True
        response.message = (f'spawn block queued: {plan.added} of {plan.requested} balls '
                            f'(taken places move to the nearest free room, or wait for it)')
        if plan.dropped:
            response.message += '; ' + plan.message().split('; ', 1)[1]
        return response

    def _enqueue(self, topic: str, msg: Any, action: Callable[[], bool | None]) -> None:
        """Queue an input for the next tick: recorded as it takes effect, then applied and
        counted in `applied` (unless the action returns False: refused as it took effect)."""
        def apply() -> None:
            if self.recorder is not None:
                self.recorder.record_input(topic, msg, self.sim)
            if action() is not False:
                self.applied[topic.removeprefix('tank/')] += 1
        self._queue.append(apply)

    def _drain(self) -> None:
        """Take every input message and service request waiting in the middleware and run
        their callbacks (which validate and queue), messages in the order they were received.

        Why: the executor takes one message per subscription (and one request per service)
        for each timer tick it also runs, so under a slow tick a burst would be applied one
        message a tick, and requests beyond the service's depth would be lost.
        """
        taken = []
        for sub in self._input_subs:
            while True:
                with sub.handle:
                    got = sub.handle.take_message(sub.msg_type, sub.raw)
                if got is None:
                    break
                msg, info = got
                taken.append((info.get('received_timestamp') or 0, len(taken), sub.callback, msg))
        taken.sort(key=lambda t: (t[0], t[1]))
        for _, _, callback, msg in taken:
            callback(msg)
        for srv in self._service_list:
            while True:
                with srv.handle:
                    request, header = srv.handle.service_take_request(srv.srv_type.Request)
                if header is None:
                    break
                srv.send_response(srv.callback(request, srv.srv_type.Response()), header)

    def sim_reset(self) -> None:
        """Back to t = 0 of the current scene."""
        self.sim.reset()
        self._tick_wall.clear()  # the real-time factor restarts with the sim clock

    # ------------------------------------------------------------------ the tick
    def _tick(self) -> None:
        clock = self.get_clock()
        stats = self.tick_stats  # a new rate replaces it (and the timer) during the tick
        stats.begin(clock.now().nanoseconds, self._next_call_ns(clock))
        try:
            self._tick_work()
        finally:
            stats.finish(clock.now().nanoseconds)

    def _next_call_ns(self, clock: Any) -> int | None:
        """When the timer calls next [ns, its clock], or None if it is cancelled."""
        left = self.timer.time_until_next_call()
        return None if left is None else clock.now().nanoseconds + left

    def _tick_work(self) -> None:
        self._drain()
        applied = bool(self._queue)
        while self._queue:
            self._queue.popleft()()
        stepped = False
        if not self.paused or self._step_requests > 0:
            if self.paused:
                self._step_requests -= 1
                self.applied['step'] += 1
            t0 = time.perf_counter()
            self.sim.measure_wrench = self.sink.wants('tank/wrench')
            self.sim.step()
            self._step_ms = (time.perf_counter() - t0) * 1e3
            if self.recorder is not None:
                self.recorder.after_step(self.sim)
            stepped = True
            for result in self.sim.spawn_reports:  # block sites placed or dropped late
                self._report_spawn(result)
            self.sim.spawn_reports.clear()
            if self.sim.last_drive.travel_clamped:
                self._warn('travel', 'tank travel limited to max_travel; clamped')
        now_wall = time.monotonic()
        self._tick_wall.append((now_wall, self.sim.time))
        if stepped or applied:  # while paused, publish only what changed
            self._publish(stepped)
        period = self.node_opts['status_period']
        if period > 0 and now_wall - self._last_status >= period:
            self._last_status = now_wall
            self._publish_status()

    def stamp(self) -> TimeMsg:
        """Sim time with publish_clock, else the node clock."""
        if self.node_opts['publish_clock']:
            return ma.time_from_sec(self.types, self.sim.time)
        return self.get_clock().now().to_msg()

    def _header(self) -> Any:
        return self.publisher.header(self.node_opts['frame_id'], self.stamp())

    def _publish(self, stepped: bool) -> None:
        self.publisher.tick(self.sim, self.sink, self.node_opts, self.cloud_fields,
                            self._header(), stepped)

    def real_time_factor(self) -> float:
        """Sim seconds per wall second over the last ~second of ticks; NaN (unknown) until two
        ticks of the current run have been timed."""
        if len(self._tick_wall) < 2:
            return math.nan
        (w0, s0), (w1, s1) = self._tick_wall[0], self._tick_wall[-1]
        while len(self._tick_wall) > 2 and w1 - self._tick_wall[0][0] > 1.0:
            self._tick_wall.popleft()
            w0, s0 = self._tick_wall[0]
        return (s1 - s0) / (w1 - w0) if w1 > w0 else math.nan

    def _publish_status(self) -> None:
        rtf = self.real_time_factor()
        sim = self.sim
        known = math.isfinite(rtf)
        hint = None if self.paused or not known else realtime.advice(sim, rtf)
        self.get_logger().info(f't={sim.time:.2f} s particles={sim.state.n} '
                               f'step={self._step_ms:.2f} ms substeps={sim.last_substeps} '
                               f'rtf={f"{rtf:.2f}" if known else "unknown"}'
                               f'{" (paused)" if self.paused else ""}'
                               + (f'; {hint}' if hint else ''))
        if not self.sink.wants('diagnostics'):
            return
        extra = {'step_ms': self._step_ms, 'real_time_factor': rtf, 'paused': self.paused,
                 'realtime_advice': hint or '',
                 **{f'rejected_{k}': v for k, v in self.rejected.items()},
                 'rejected_total': sum(self.rejected.values()),
                 **{f'applied_{k}': v for k, v in self.applied.items()},
                 **self.tick_stats.values()}
        if self.foxglove is not None:  # client messages refused before decoding, and the rest
            extra.update({f'foxglove_{k}': v for k, v in self.foxglove.server.stats().items()})
        record_error = self._record_error
        if self.recorder is not None:
            stats = self.recorder.stats()
            extra.update({f'record_{k}': v for k, v in stats.items()})
            record_error = stats.get('error') or ''
        elif record_error:
            extra.update({'record_recording': False, 'record_path': self.node_opts['record'],
                          'record_error': record_error})

        def judge(values: dict[str, str]) -> Status:
            if values.get('contained') != 'true':
                return Status('error', 'particles outside the tank')
            if record_error:
                return Status('warn', f'not recording: {record_error}')
            if known and rtf < 0.9 and not self.paused:
                return Status('warn', f'slower than real time (rtf {rtf:.2f})'
                              + (f': {hint}' if hint else ''))
            return Status('ok', 'running' if not self.paused else 'paused')

        self.publisher.diagnostics(sim, self.sink, self._header, extra, judge)

    # ------------------------------------------------------------------ recording
    def _start_recorder(self) -> None:
        path = self.node_opts['record']
        if not path:
            return
        try:
            from .bags.record import NodeRecorder
        except ImportError as exc:  # pragma: no cover - bags ship with the package
            self.get_logger().error(f'record: recording unavailable ({exc})')
            return
        try:
            self.recorder = NodeRecorder(self, path)
            self._record_error = ''
        except Exception as exc:  # noqa: BLE001 - any start-up failure: say it, keep simulating
            self.get_logger().error(f'record: cannot record to {path!r}: {exc}; simulating '
                                    f'without recording')
            self.recorder = None
            self._record_error = f'cannot record to {path!r}: {exc}'

    def close(self) -> None:
        """Stop the Foxglove server and close the recording (if any) so the bag is complete."""
        if self.foxglove is not None:
            self.foxglove.close()
            self.foxglove = None
        if self.recorder is not None:
            self.recorder.close()
            self.recorder = None


def main(args: list[str] | None = None) -> None:
    """Entry point of `water-tank-sim` / `ros2 run water_tank_sim water_tank_sim`."""
    heap.keep_freed_memory()  # a tick's megabytes stay mapped for the next (heap.py)
    rclpy.init(args=args)
    node = None
    try:
        node = WaterTankNode()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        # SIGTERM shuts the context down under a running tick, whose publish then fails;
        # that is a normal stop. Anything else is a real error.
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            node.close()
            node.destroy_node()
        rclpy.try_shutdown()


__all__ = ['NodeSink', 'WaterTankNode', 'main']


if __name__ == '__main__':
    main()
