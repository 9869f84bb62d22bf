"""The tank: a convex polyhedron of wall planes with a pose and a velocity, and its driver."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from msg_adapters.geometry import safe_norm

from .config import SPEC_BY_NAME
from .errors import InputError
from .quaternion import quat_conj, quat_integrate, quat_mul, quat_to_axis_angle, quat_to_matrix

IDENTITY_Q = np.array([0.0, 0.0, 0.0, 1.0])
# update()'s acceleration limits for callers that pass only the speed limits.
_ACCEL_DEFAULT = (SPEC_BY_NAME['max_linear_accel'].default,
                  SPEC_BY_NAME['max_angular_accel'].default)


class TankWalls(NamedTuple):
    """The moving convex tank as the wall kernels read it (Tank.walls()), world frame.

    normals (M, 3), offsets (M,) [m]: inward planes n . x >= d; position (3,) [m]: tank
    origin; velocity (3,) [m/s]; omega (3,) [rad/s]: angular velocity.
    """

    normals: np.ndarray
    offsets: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    omega: np.ndarray


class Tank:
    """A convex tank given by inward wall planes in the tank frame.

    A point ``x_t`` (tank frame) is inside wall k when ``normals[k] . x_t - offsets[k] >= 0``;
    a sphere of radius r is inside when that signed distance is ``>= r`` for every wall.

    Attributes:
        normals (M, 3) float64: inward unit normals [tank frame].
        offsets (M,) float64 [m]: plane offsets [tank frame].
        position (3,) float64 [m, world]: tank-frame origin (the tank centre) in the world.
        orientation (4,) float64: unit quaternion x, y, z, w, tank -> world.
        omega (3,) float64 [rad/s, world]: angular velocity.
        velocity (3,) float64 [m/s, world]: linear velocity of the tank origin.
    """

    def __init__(self, normals: np.ndarray, offsets: np.ndarray) -> None:
        normals = np.asarray(normals, dtype=np.float64)
        norms = np.linalg.norm(normals, axis=1)
        if np.any(norms < 1e-12):
            msg = 'tank: a wall normal has zero length'
            raise ValueError(msg)
        self.normals = normals / norms[:, None]
        self.offsets = np.asarray(offsets, dtype=np.float64) / norms
        if not np.all(self.offsets < 0.0):
            msg = 'tank: the tank-frame origin must lie strictly inside every wall'
            raise ValueError(msg)
        self.position = np.zeros(3)
        self.orientation = IDENTITY_Q.copy()
        self.omega = np.zeros(3)
        self.velocity = np.zeros(3)
        self.vertices, self.faces, self.edges = polyhedron(self.normals, self.offsets)
        # World-frame planes, refreshed by update_world_planes().
        self.world_normals = self.normals.copy()
        self.world_offsets = self.offsets.copy()

    @classmethod
    def box(cls, size: tuple[float, float, float]) -> Tank:
        """An axis-aligned box of inner size (sx, sy, sz) [m] centred on the tank origin."""
        sx, sy, sz = (float(s) for s in size)
        normals = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]],
                           dtype=np.float64)
        half = np.array([sx, sx, sy, sy, sz, sz]) / 2.0
        return cls(normals, -half)

    @property
    def bounding_radius(self) -> float:
        """Largest distance from the tank origin to a vertex [m] (R in the CFL rule)."""
        return float(np.max(np.linalg.norm(self.vertices, axis=1)))

    def volume(self) -> float:
        """Inner volume [m^3] (sum of pyramids from the origin over the faces)."""
        vol = 0.0
        for k, face in enumerate(self.faces):
            pts = self.vertices[face]
            area_vec = np.zeros(3)
            for a in range(1, len(face) - 1):
                area_vec += np.cross(pts[a] - pts[0], pts[a + 1] - pts[0]) / 2.0
            vol += abs(np.dot(area_vec, self.normals[k])) * (-self.offsets[k]) / 3.0
        return float(vol)

    def rotation(self) -> np.ndarray:
        """(3, 3) rotation matrix tank -> world."""
        return quat_to_matrix(self.orientation)

    def update_world_planes(self) -> None:
        """Recompute the wall planes in the world frame from the current pose."""
        rot = self.rotation()
        self.world_normals = self.normals @ rot.T
        self.world_offsets = self.offsets + self.world_normals @ self.position

    def advance(self, h: float) -> None:
        """Move the tank by its velocities over h seconds and refresh the world planes."""
        if np.any(self.omega):
            self.orientation = quat_integrate(self.orientation, self.omega, h)
        if np.any(self.velocity):
            self.position = self.position + self.velocity * h
        self.update_world_planes()

    def walls(self) -> TankWalls:
        """The world-frame planes and rigid motion as the wall kernels read them (walls.py)."""
        return TankWalls(self.world_normals, self.world_offsets, self.position, self.velocity,
                         self.omega)

    def to_world(self, pts_tank: np.ndarray) -> np.ndarray:
        """Tank-frame points (k, 3) -> world frame."""
        return pts_tank @ self.rotation().T + self.position

    def to_tank(self, pts_world: np.ndarray) -> np.ndarray:
        """World-frame points (k, 3) -> tank frame."""
        return (pts_world - self.position) @ self.rotation()

    def vel_to_world(self, vel_tank: np.ndarray, pts_world: np.ndarray) -> np.ndarray:
        """Velocities given relative to the tank (tank frame) -> absolute world velocities."""
        rel = pts_world - self.position
        return vel_tank @ self.rotation().T + self.velocity + np.cross(self.omega, rel)

    def clearance(self, pts_tank: np.ndarray) -> np.ndarray:
        """(k,) smallest signed distance of each tank-frame point to the walls [m]."""
        return np.min(pts_tank @ self.normals.T - self.offsets, axis=1)

    def clip_inside(self, pts_tank: np.ndarray, margin: np.ndarray | float) -> tuple[np.ndarray,
                                                                                       int]:
        """Project tank-frame points so each is ``margin`` inside every wall.

        Returns:
            The clipped points and how many of them moved.
        """
        pts = np.array(pts_tank, dtype=np.float64, copy=True)
        margin = np.broadcast_to(np.asarray(margin, dtype=np.float64), (len(pts),))
        moved = np.zeros(len(pts), dtype=bool)
        for _ in range(8):  # alternating projections; one sweep is exact for a box
            any_out = False
            for k in range(len(self.offsets)):
                s = pts @ self.normals[k] - self.offsets[k] - margin
                out = s < 0.0
                if out.any():
                    pts[out] -= s[out, None] * self.normals[k]
                    moved |= out
                    any_out = True
            if not any_out:
                break
        return pts, int(moved.sum())

    def reset_pose(self) -> None:
        """Back to the identity pose at rest."""
        self.position = np.zeros(3)
        self.orientation = IDENTITY_Q.copy()
        self.omega = np.zeros(3)
        self.velocity = np.zeros(3)
        self.update_world_planes()


def polyhedron(normals: np.ndarray, offsets: np.ndarray) -> tuple[np.ndarray, list[list[int]],
                                                                   np.ndarray]:
    """Vertices, faces and edges of the convex polyhedron ``normals . x >= offsets``.

    Returns:
        vertices (V, 3) [m, tank frame]; faces: per wall, its vertex indices in order around the
        face; edges (E, 2) int64, each once.
    """
    m = len(offsets)
    verts: list[np.ndarray] = []
    for a in range(m):
        for b in range(a + 1, m):
            for c in range(b + 1, m):
                mat = normals[[a, b, c]]
                if abs(np.linalg.det(mat)) < 1e-12:
                    continue
                x = np.linalg.solve(mat, offsets[[a, b, c]])
                if np.all(normals @ x - offsets >= -1e-9):
                    if not any(np.linalg.norm(x - v) < 1e-9 for v in verts):
                        verts.append(x)
    if len(verts) < 4:
        msg = 'tank: the wall planes do not enclose a bounded volume'
        raise ValueError(msg)
    vertices = np.array(verts)
    on = np.abs(vertices @ normals.T - offsets) < 1e-9  # (V, M)
    faces: list[list[int]] = []
    edge_set: set[tuple[int, int]] = set()
    for k in range(m):
        idx = np.flatnonzero(on[:, k])
        if len(idx) < 3:
            faces.append([int(i) for i in idx])
            continue
        centre = vertices[idx].mean(axis=0)
        u = vertices[idx[0]] - centre
        u /= np.linalg.norm(u)
        w = np.cross(normals[k], u)
        ang = np.arctan2((vertices[idx] - centre) @ w, (vertices[idx] - centre) @ u)
        ring = [int(i) for i in idx[np.argsort(ang)]]
        faces.append(ring)
        for a in range(len(ring)):
            e = (ring[a], ring[(a + 1) % len(ring)])
            edge_set.add((min(e), max(e)))
    edges = np.array(sorted(edge_set), dtype=np.int64).reshape(-1, 2)
    return vertices, faces, edges


# Pose targets: a part (position or attitude) is reached once its remaining error is below
# this [m or rad] and its velocity below one tick's change at the acceleration limit; the
# driver then snaps it onto the target (the only step in its motion that is not v * dt).
POSE_TOLERANCE = 1e-9
# The velocity of the last moving tick is a * dt up to the round-off of its sum of a * dt
# steps; this relative slack lets it stop on the target that tick instead of the next.
SNAP_SLACK = 1e-12


@dataclass
class DriveStatus:
    """What the driver did in one tick, for warnings and diagnostics."""

    travel_clamped: bool = False
    cmd_timed_out: bool = False


class PoseTarget(NamedTuple):
    """A pose target: position (3,) [m, world] of the tank centre and orientation (4,) unit
    quaternion x, y, z, w, tank -> world."""

    position: np.ndarray
    orientation: np.ndarray


class TankDriver:
    """Turns tank commands into the tank's velocities, once per tick (turtlesim style).

    - ``set_target_orientation``: the tank slews toward the target attitude at no more than
      ``max_angular_speed`` [rad/s] (walls never teleport, so wall velocity stays real); it
      cancels any angular velocity command.
    - ``set_cmd_vel``: world-frame angular [rad/s] and linear [m/s] velocity, clamped to the
      limits, zeroed when no command arrives for ``cmd_timeout`` [s]; a non-zero angular part
      cancels the attitude target.
    - ``set_target_pose``: the tank centre moves to the target position [m, world] and the
      tank turns to the target attitude, each with bounded speed (``max_linear_speed``,
      ``max_angular_speed``) and acceleration (``max_linear_accel`` [m/s^2],
      ``max_angular_accel`` [rad/s^2]), braking so that it stops on the target without
      overshoot (see ``_pose_velocities``). Only this motion is acceleration-limited: the
      attitude target and cmd_vel change the velocities at once, as they always have.
    - The latest command wins: a pose target cancels the attitude target and the whole
      cmd_vel (linear and angular); ``set_target_orientation`` or ``set_cmd_vel`` cancel the
      pose target (the attitude target or the velocity command then drives the tank alone).
    - The tank centre stays within ``max_travel`` [m] of where it started (clamped); a pose
      target beyond it is refused.
    """

    def __init__(self, tank: Tank) -> None:
        self.tank = tank
        self.target: np.ndarray | None = None
        self.pose: PoseTarget | None = None
        self.cmd_omega = np.zeros(3)
        self.cmd_vel = np.zeros(3)
        self.cmd_time: float | None = None
        self.home = tank.position.copy()

    def reset(self) -> None:
        """Forget every command."""
        self.target = None
        self.pose = None
        self.cmd_omega = np.zeros(3)
        self.cmd_vel = np.zeros(3)
        self.cmd_time = None
        self.home = self.tank.position.copy()

    def set_target_orientation(self, q_xyzw: np.ndarray) -> None:
        """Slew toward this attitude (unit quaternion x, y, z, w, tank -> world)."""
        q = np.asarray(q_xyzw, dtype=np.float64)
        if q.shape != (4,) or not np.all(np.isfinite(q)) or safe_norm(q) < 1e-9:
            msg = 'orientation target must be a finite, non-zero quaternion'
            raise InputError(msg)
        self.target = unit_quaternion(q)
        self.cmd_omega = np.zeros(3)
        self.pose = None

    def set_target_pose(self, position: np.ndarray, q_xyzw: np.ndarray,
                        max_travel: float) -> None:
        """Move to this pose: tank centre ``position`` (3,) [m, world] and attitude ``q_xyzw``
        (quaternion x, y, z, w, tank -> world; a non-unit one is normalised).

        Args:
            position: target of the tank centre [m, world].
            q_xyzw: target attitude.
            max_travel: how far the centre may be from ``home`` [m] (cfg.max_travel).

        Raises:
            InputError: a non-finite position or quaternion, a zero quaternion, or a position
                farther than ``max_travel`` from home.
        """
        pos = self.check_pose(position, max_travel)
        q = np.asarray(q_xyzw, dtype=np.float64)
        if q.shape != (4,) or not np.all(np.isfinite(q)):
            msg = (f'pose target: orientation must be 4 finite numbers (x, y, z, w), got '
                   f'{q.tolist()}')
            raise InputError(msg)
        if safe_norm(q) < 1e-9:
            msg = 'pose target: orientation quaternion has zero norm'
            raise InputError(msg)
        self.pose = PoseTarget(pos.copy(), unit_quaternion(q))
        self.target = None
        self.cmd_vel = np.zeros(3)
        self.cmd_omega = np.zeros(3)
        self.cmd_time = None

    def check_pose(self, position: np.ndarray, max_travel: float) -> np.ndarray:
        """The position of a pose target as (3,) float64 [m, world], if the tank may go there.

        Raises:
            InputError: not 3 finite numbers, or farther than ``max_travel`` [m] from home.
        """
        pos = np.asarray(position, dtype=np.float64)
        if pos.shape != (3,) or not np.all(np.isfinite(pos)):
            msg = f'pose target: position must be 3 finite numbers [m], got {pos.tolist()}'
            raise InputError(msg)
        dist = safe_norm(pos - self.home)
        if not dist <= max_travel:
            msg = (f'pose target: position is {dist:.6g} m from the tank home '
                   f'{self.home.tolist()}, beyond max_travel = {max_travel:g} m; ignored')
            raise InputError(msg)
        return pos

    def set_cmd_vel(self, linear: np.ndarray, angular: np.ndarray, now: float) -> None:
        """A velocity command received at sim time ``now`` [s] (world frame)."""
        linear = np.asarray(linear, dtype=np.float64)
        angular = np.asarray(angular, dtype=np.float64)
        if not (np.all(np.isfinite(linear)) and np.all(np.isfinite(angular))):
            msg = 'velocity command must be finite'
            raise InputError(msg)
        self.cmd_vel = linear.copy()
        self.cmd_omega = angular.copy()
        self.cmd_time = now
        self.pose = None
        if np.any(angular):
            self.target = None

    def update(self, now: float, dt: float, max_angular: float, max_linear: float,
               timeout: float, max_travel: float, max_linear_accel: float = _ACCEL_DEFAULT[0],
               max_angular_accel: float = _ACCEL_DEFAULT[1]) -> DriveStatus:
        """Set the tank's omega and velocity for the tick starting at ``now`` lasting ``dt``.

        Args:
            now: sim time [s] at the start of the tick.
            dt: tick length [s].
            max_angular: angular speed limit [rad/s].
            max_linear: linear speed limit [m/s].
            timeout: cmd_vel is zeroed after this long without a command [s].
            max_travel: the centre stays within this distance of home [m].
            max_linear_accel: acceleration limit toward a pose target [m/s^2].
            max_angular_accel: angular acceleration limit toward a pose target [rad/s^2].
                Both acceleration limits default to the configuration's defaults.
        """
        status = DriveStatus()
        tank = self.tank
        if self.cmd_time is not None and now - self.cmd_time > timeout:
            self.cmd_vel = np.zeros(3)
            self.cmd_omega = np.zeros(3)
            self.cmd_time = None
            status.cmd_timed_out = True
        limit = max_travel
        if self.pose is not None:
            vel, omega = self._pose_velocities(dt, (max_linear, max_linear_accel),
                                               (max_angular, max_angular_accel))
            limit = max_travel + POSE_TOLERANCE  # round-off of a target on the bound
        else:
            omega = clamp_norm(self.cmd_omega, max_angular)
            if self.target is not None:
                err = quat_mul(self.target, quat_conj(tank.orientation))
                angle, axis = quat_to_axis_angle(err)
                if angle < 1e-12:
                    omega = np.zeros(3)
                    tank.orientation = self.target.copy()
                    self.target = None
                else:
                    # Never overshoot: arrive in whole ticks at no more than the slew limit.
                    omega = axis * min(max_angular, angle / dt)
            vel = clamp_norm(self.cmd_vel, max_linear)
        nxt = tank.position + vel * dt - self.home
        dist = float(np.linalg.norm(nxt))
        if dist > limit and np.any(vel):  # a still tank parked on the bound stays put
            nxt *= max_travel / dist
            vel = (self.home + nxt - tank.position) / dt
            # a clamp of round-off (a tank moving along the bound) is not worth a warning
            status.travel_clamped = dist > max_travel * (1.0 + 1e-9) + 1e-12
        tank.omega = omega
        tank.velocity = vel
        return status

    def _pose_velocities(self, dt: float, linear: tuple[float, float],
                         angular: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
        """Velocity [m/s] and omega [rad/s] of this tick toward the pose target.

        Per part, with the error e (the position error [m], or the rotation vector axis * angle
        of target * conj(current) [rad]), its size d, the current velocity v and the limits
        (v_max, a_max) = ``linear`` or ``angular``: the wanted velocity points along e with the
        speed min(v_max, braking_speed(d)), and v moves toward it by at most a_max * dt. From
        rest the motion is a straight line (a rotation about one axis) that stops exactly on
        the target. A part whose d and |v| are within POSE_TOLERANCE and a_max * dt snaps onto
        the target at rest; the target is done when both parts are.
        """
        tank, pose = self.tank, self.pose
        e_lin = pose.position - tank.position
        d_lin = float(np.linalg.norm(e_lin))
        vel = approach_velocity(e_lin, d_lin, tank.velocity, linear, dt)
        q_err = quat_mul(pose.orientation, quat_conj(tank.orientation))
        d_ang, axis = quat_to_axis_angle(q_err)
        omega = approach_velocity(axis * d_ang, d_ang, tank.omega, angular, dt)
        snapped = 0
        if vel is None:
            tank.position = pose.position.copy()
            vel = np.zeros(3)
            snapped += 1
        if omega is None:
            tank.orientation = pose.orientation.copy()
            omega = np.zeros(3)
            snapped += 1
        if snapped:
            tank.update_world_planes()  # the snap is a pose change even if no substep runs
        if snapped == 2:
            self.pose = None
        return vel, omega


def unit_quaternion(q: np.ndarray) -> np.ndarray:
    """A finite non-zero quaternion (4,) scaled to unit norm (also when its squares
    overflow)."""
    with np.errstate(over='ignore'):
        norm = float(np.linalg.norm(q))
    if not math.isfinite(norm):  # its squares overflow (|q_i| > 1e154): scale first
        q = q / float(np.max(np.abs(q)))
        norm = float(np.linalg.norm(q))
    return q / norm


def braking_speed(dist: float, accel: float, dt: float) -> float:
    """The fastest speed [m/s or rad/s] to move at this tick over a remaining distance
    ``dist`` [m or rad] such that slowing down by at most ``accel * dt`` per tick afterwards
    stops exactly at the target, never past it.

    With u = accel * dt and D = accel * dt^2, moving at s this tick and then at s - u,
    s - 2u, ... down to 0 covers B(s) = dt * sum_j max(s - j u, 0); B(k u) = D k (k + 1) / 2
    and B is linear between, so s = B^-1(dist). It is at most dist / dt (one tick), and
    B(s) - s dt = B(s - u): the next tick's braking speed is exactly s - u, so following it
    never needs more than the acceleration limit (the continuous sqrt(2 a d) would).
    """
    if not dist > 0.0:
        return 0.0
    u = accel * dt
    big_d = u * dt
    k = math.floor((math.sqrt(1.0 + 8.0 * dist / big_d) - 1.0) / 2.0)
    while k > 0 and big_d * k * (k + 1) / 2.0 > dist:  # round-off of the square root
        k -= 1
    while big_d * (k + 1) * (k + 2) / 2.0 <= dist:
        k += 1
    return k * u + (dist - big_d * k * (k + 1) / 2.0) / (dt * (k + 1))


def approach_velocity(err: np.ndarray, dist: float, vel: np.ndarray,
                      limits: tuple[float, float], dt: float) -> np.ndarray | None:
    """This tick's velocity (3,) toward a target at error ``err`` (3,) of size ``dist``,
    from velocity ``vel`` (3,), with ``limits`` = (speed, acceleration); None when the target
    is reached (dist < POSE_TOLERANCE and |vel| <= accel * dt, to SNAP_SLACK): snap onto it
    at rest.

    Units: [m, m/s, m/s^2] for a position, [rad, rad/s, rad/s^2] for a rotation vector.
    """
    speed, accel = limits
    step = accel * dt
    if dist < POSE_TOLERANCE and float(np.linalg.norm(vel)) <= step * (1.0 + SNAP_SLACK):
        return None
    want = np.zeros(3)
    if dist > 0.0:
        want = err * (min(speed, braking_speed(dist, accel, dt)) / dist)
    return vel + clamp_norm(want - vel, step)


def clamp_norm(v: np.ndarray, limit: float) -> np.ndarray:
    """v scaled down to |v| <= limit, keeping its direction (also when |v|^2 overflows)."""
    v = np.asarray(v, dtype=np.float64)
    with np.errstate(over='ignore'):  # an overflowing square takes the scaled path below
        n = float(np.linalg.norm(v))
    if math.isfinite(n):  # the plain formula, so ordinary commands round as they always did
        return v * (limit / n) if n > limit else v.copy()
    u = v / float(np.max(np.abs(v)))  # its squares overflow: the direction without them
    return u * (limit / float(np.linalg.norm(u)))


def max_wall_speed(tank: Tank) -> float:
    """Upper bound of wall speed |v| + |omega| * R [m/s]."""
    return float(np.linalg.norm(tank.velocity) + np.linalg.norm(tank.omega)
                 * tank.bounding_radius)


__all__ = ['Tank', 'TankDriver', 'TankWalls', 'DriveStatus', 'PoseTarget', 'POSE_TOLERANCE',
           'approach_velocity', 'braking_speed', 'clamp_norm', 'polyhedron', 'max_wall_speed',
           'safe_norm', 'unit_quaternion']
