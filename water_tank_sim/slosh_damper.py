"""Example closed loop: damp the tank's first sloshing mode by moving the tank (node
`slosh_damper`).

The node reads two wave gauges on opposite walls (``tank/gauges``) and commands the tank's
linear velocity (``tank/cmd_vel``) in proportion to their difference. Copy it as the start of
your own controller: it only uses the node's public topics.

Control law. With eta+ and eta- the free-surface heights at the +axis and -axis walls [m],
    q = eta+ - eta-                          [m]    (the first mode's wall elevation difference)
    v = clamp(K (q - q_slow), max_speed)     [m/s]  (along the tank axis ``axis``)
where q_slow follows q with the time constant ``washout`` (a first-order low-pass, so
q - q_slow is q without its steady part). Why it damps: the first mode's coordinate obeys
    q'' + omega^2 q = -G a,     G = 8 L omega^2 / (pi^2 g)  (1.67 for L = 1 m, h = 0.25 m)
for a tank acceleration a along the axis (linear theory: a steady acceleration a tilts the
surface to slope -a / g, whose first-mode part has q = -(8 L / pi^2) a / g; L the tank length,
h the depth, omega^2 = g (pi / L) tanh(pi h / L)). A velocity v = K q is an acceleration
a = K q', so the loop adds G K q' to the left-hand side: the damping ratio is
zeta = G K / (2 omega), 0.19 per unit of K [1/s] for the 1 m cube with 0.25 m of water. The
higher odd modes show at the walls with the same sign, so the same law damps them too, less
(the third mode: 0.04 per unit of K). With the wrong sign (gauges swapped) the loop pumps
energy in, so the node checks the order of the gauges' points in the layout label.
The washout keeps a steady q (a tilted tank, a bias of the wall gauges) from driving the tank
at a steady speed into max_travel: since q_slow' = (q - q_slow) / washout, the tank moves by
K * washout * q_slow in all (unclamped), never more than K * washout * max |q|. It barely
touches the mode: a phase lead of atan(1 / (omega washout)), 3 deg at 4 s.

Frames and units. The gauges are heights above the tank floor at points of the tank frame;
the command is a velocity along the tank's ``axis`` turned into the world frame with the latest
``tank/pose`` (identity until one arrives), as ``tank/cmd_vel`` wants it; angular velocity is
always zero, so the scene's own tilt commands still apply. The washout runs on the node's
clock: wall time, or sim time with use_sim_time:=true (and the simulator's
publish_clock:=true). SI units throughout (m, s).

Topics: sub ``tank/gauges`` (std_msgs/Float64MultiArray), ``tank/pose``
(geometry_msgs/PoseStamped); pub ``tank/cmd_vel`` (geometry_msgs/Twist), one per gauges
message. When the gauges stop, so do the commands, and the simulator zeroes the velocity after
its cmd_timeout. A velocity command cancels a ``tank/pose_cmd`` motion: do not run both.

Parameters (all live):
    gain [1/s] (1.0): K.
    max_speed [m/s] (0.25): |v| limit.
    washout [s] (4.0): time constant of q_slow; 0 turns the washout off (v = K q).
    plus_gauge, minus_gauge (1, 0): indices into the gauges message of the +axis and -axis
        wall gauges (the default suits ``gauges:="[-0.5, 0.0, 0.5, 0.0]"``).
    axis ('x'): the tank axis the two walls face, 'x' or 'y'.

Run: `ros2 run water_tank_sim slosh_damper` or `python -m water_tank_sim.slosh_damper`.
"""

from __future__ import annotations

import math

import rclpy
from geometry_msgs.msg import PoseStamped, Twist
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray

AXES = ('x', 'y')
# name: (default, lowest, highest, description); a number may be given as an int or a float
PARAMS = {
    'gain': (1.0, 0.0, 20.0, 'K: commanded speed per metre of wall difference [1/s]'),
    'max_speed': (0.25, 0.0, 2.0, 'limit of the commanded speed [m/s]'),
    'washout': (4.0, 0.0, 600.0, 'time constant of the steady part of q left out [s]; 0: none'),
    'plus_gauge': (1, 0, 1023, 'index in tank/gauges of the gauge on the +axis wall'),
    'minus_gauge': (0, 0, 1023, 'index in tank/gauges of the gauge on the -axis wall'),
    'axis': ('x', None, None, "the tank axis the two walls face: 'x' or 'y'"),
}


class ModeDamper:
    """The control law alone (no ROS): v = clamp(K (q - q_slow), max_speed) [m/s].

    Args:
        gain: K [1/s]; max_speed: |v| limit [m/s]; washout: time constant of q_slow [s]
            (0: no washout).
    """

    def __init__(self, gain: float, max_speed: float, washout: float) -> None:
        self.gain = gain
        self.max_speed = max_speed
        self.washout = washout
        self.q_slow = 0.0  # [m] the steady part of q seen so far

    def command(self, q: float, dt: float) -> float:
        """Velocity [m/s] along the axis for the wall difference ``q`` [m], ``dt`` [s] after
        the previous call (0 on the first)."""
        if self.washout > 0.0:
            self.q_slow += (q - self.q_slow) * min(1.0, dt / self.washout)
            q -= self.q_slow
        else:
            self.q_slow = 0.0
        v = self.gain * q
        return max(-self.max_speed, min(self.max_speed, v))


def gauge_points(label: str) -> list[tuple[float, float]] | None:
    """The gauges' points (x, y) [m, tank frame] named by a layout label
    'x=-0.5,y=0;x=0.5,y=0', or None if it does not read so."""
    points = []
    try:
        for name in label.split(';'):
            parts = dict(kv.split('=') for kv in name.split(','))
            points.append((float(parts['x']), float(parts['y'])))
    except (ValueError, KeyError):
        return None
    return points


def axis_in_world(q_xyzw: tuple[float, float, float, float], axis: str) -> tuple[float, ...]:
    """The tank's x or y axis as a world-frame unit vector (a column of the rotation of the
    unit quaternion x, y, z, w, tank -> world)."""
    x, y, z, w = q_xyzw
    if axis == 'x':
        return (1 - 2 * (y * y + z * z), 2 * (x * y + z * w), 2 * (x * z - y * w))
    return (2 * (x * y - z * w), 1 - 2 * (x * x + z * z), 2 * (y * z + x * w))


def refusal(name: str, value: object) -> str | None:
    """Why ``value`` cannot be parameter ``name`` (None if it can)."""
    default, lo, hi, _ = PARAMS[name]
    if name == 'axis':
        return None if value in AXES else f"axis must be 'x' or 'y', not {value!r}"
    kinds = (int,) if isinstance(default, int) else (int, float)
    if isinstance(value, bool) or not isinstance(value, kinds) or not lo <= value <= hi:
        whole = ' a whole' if isinstance(default, int) else ' a'
        return f'{name} must be{whole} number in [{lo:g}, {hi:g}], not {value!r}'
    return None


class SloshDamper(Node):
    """tank/gauges in, tank/cmd_vel out: damps the first sloshing mode (module docstring)."""

    def __init__(self, **kwargs) -> None:
        super().__init__('slosh_damper', **kwargs)
        for name, (default, lo, hi, text) in PARAMS.items():
            self.declare_parameter(name, default, ParameterDescriptor(
                description=text, dynamic_typing=True,
                additional_constraints='x or y' if lo is None else f'[{lo:g}, {hi:g}]'))
            reason = refusal(name, self.get_parameter(name).value)
            if reason:
                self.get_logger().error(f'{reason}; using {default!r}')
                self.set_parameters([Parameter(name, value=default)])
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self.law = ModeDamper(0.0, 0.0, 0.0)
        self.orientation = (0.0, 0.0, 0.0, 1.0)  # tank -> world, from tank/pose
        self.last_time = None  # clock time of the previous gauges message
        self.checked = None  # (label, indices, axis) whose gauge order was checked
        self.order_ok = True
        self.pub = self.create_publisher(Twist, 'tank/cmd_vel', 10)
        latest = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
        self.create_subscription(Float64MultiArray, 'tank/gauges', self._on_gauges, latest)
        self.create_subscription(PoseStamped, 'tank/pose', self._on_pose, latest)

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        for p in params:
            reason = refusal(p.name, p.value) if p.name in PARAMS else None
            if reason:
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _on_pose(self, msg: PoseStamped) -> None:
        o = msg.pose.orientation
        norm = math.sqrt(o.x * o.x + o.y * o.y + o.z * o.z + o.w * o.w)
        if math.isfinite(norm) and norm > 0.0:
            self.orientation = (o.x / norm, o.y / norm, o.z / norm, o.w / norm)

    def _on_gauges(self, msg: Float64MultiArray) -> None:
        p = {name: self.get_parameter(name).value for name in PARAMS}
        plus, minus = p['plus_gauge'], p['minus_gauge']
        data = msg.data
        if len(data) <= max(plus, minus):
            self.get_logger().warning(
                f'tank/gauges: {len(data)} heights, but plus_gauge={plus} and minus_gauge='
                f'{minus} need {max(plus, minus) + 1}; ignored (set the node\'s gauges)',
                throttle_duration_sec=2.0)
            return
        q = data[plus] - data[minus]
        if not math.isfinite(q):
            self.get_logger().warning('tank/gauges: a height is NaN or inf; ignored',
                                      throttle_duration_sec=2.0)
            return
        if not self._gauge_order_ok(msg, plus, minus, p['axis']):
            return
        now = self.get_clock().now().nanoseconds * 1e-9
        dt = 0.0 if self.last_time is None else max(0.0, now - self.last_time)
        self.last_time = now
        law = self.law
        law.gain, law.max_speed, law.washout = (float(p[k]) for k in
                                                ('gain', 'max_speed', 'washout'))
        v = law.command(q, dt)
        ex, ey, ez = axis_in_world(self.orientation, p['axis'])
        cmd = Twist()
        cmd.linear.x, cmd.linear.y, cmd.linear.z = v * ex, v * ey, v * ez
        self.pub.publish(cmd)

    def _gauge_order_ok(self, msg: Float64MultiArray, plus: int, minus: int,
                        axis: str) -> bool:
        """Once per layout and setting: say which gauges are used and check the +axis one lies
        beyond the -axis one (else the loop would pump energy in: no command)."""
        label = msg.layout.dim[0].label if msg.layout.dim else ''
        key = (label, plus, minus, axis)
        if key == self.checked:
            return self.order_ok
        self.checked = key
        points = gauge_points(label)
        log = self.get_logger()
        if points is None or len(points) <= max(plus, minus):
            log.warning(f'tank/gauges: layout label {label!r} does not name the points; using '
                        f'gauges {plus} (+{axis} wall) and {minus} (-{axis} wall) unchecked')
            self.order_ok = True
            return True
        k = AXES.index(axis)
        self.order_ok = points[plus][k] > points[minus][k]
        names = label.split(';')
        if self.order_ok:
            log.info(f'damping with q = eta({names[plus]}) - eta({names[minus]}), '
                     f'v_{axis} = gain * (q - q_slow)')
        else:
            log.error(f'plus_gauge {plus} ({names[plus]}) is not on the +{axis} side of '
                      f'minus_gauge {minus} ({names[minus]}): that sign would excite the '
                      f'sloshing; not commanding (swap the two parameters)')
        return self.order_ok


def main(args: list[str] | None = None) -> None:
    """Entry point of `slosh_damper` / `ros2 run water_tank_sim slosh_damper`."""
    rclpy.init(args=args)
    node = None
    try:
        node = SloshDamper()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        # SIGTERM shuts the context down under a running spin; that is a normal stop.
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


__all__ = ['ModeDamper', 'SloshDamper', 'axis_in_world', 'gauge_points', 'main']


if __name__ == '__main__':
    main()
