"""The tank: a convex polyhedron of wall planes with a pose and a velocity, and its driver."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from msg_adapters.geometry import safe_norm

from .errors import InputError
from .quaternion import quat_conj, quat_integrate, quat_mul, quat_to_axis_angle, quat_to_matrix

IDENTITY_Q = np.array([0.0, 0.0, 0.0, 1.0])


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


@dataclass
class DriveStatus:
    """What the driver did in one tick, for warnings and diagnostics."""

    travel_clamped: bool = False
    cmd_timed_out: bool = False


class TankDriver:
    """Turns tank commands into the tank's velocities, once per tick (turtlesim style).

    - ``set_target_orientation``: the tank slews toward the target attitude at no more than
      ``max_angular_speed`` [rad/s] (walls never teleport, so wall velocity stays real); it
      cancels any angular velocity command.
    - ``set_cmd_vel``: world-frame angular [rad/s] and linear [m/s] velocity, clamped to the
      limits, zeroed when no command arrives for ``cmd_timeout`` [s]; a non-zero angular part
      cancels the attitude target.
    - The tank centre stays within ``max_travel`` [m] of where it started (clamped).
    """

    def __init__(self, tank: Tank) -> None:
        self.tank = tank
        self.target: np.ndarray | None = None
        self.cmd_omega = np.zeros(3)
        self.cmd_vel = np.zeros(3)
        self.cmd_time: float | None = None
        self.home = tank.position.copy()

    def reset(self) -> None:
        """Forget every command."""
        self.target = None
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
        with np.errstate(over='ignore'):
            norm = float(np.linalg.norm(q))
        if not math.isfinite(norm):  # its squares overflow (|q_i| > 1e154): scale first
            q = q / float(np.max(np.abs(q)))
            norm = float(np.linalg.norm(q))
        self.target = q / norm
        self.cmd_omega = np.zeros(3)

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
        if np.any(angular):
            self.target = None

    def update(self, now: float, dt: float, max_angular: float, max_linear: float,
               timeout: float, max_travel: float) -> DriveStatus:
        """Set the tank's omega and velocity for the tick starting at ``now`` lasting ``dt``."""
        status = DriveStatus()
        tank = self.tank
        if self.cmd_time is not None and now - self.cmd_time > timeout:
            self.cmd_vel = np.zeros(3)
            self.cmd_omega = np.zeros(3)
            self.cmd_time = None
            status.cmd_timed_out = True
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
        if dist > max_travel:
            nxt *= max_travel / dist
            vel = (self.home + nxt - tank.position) / dt
            status.travel_clamped = True
        tank.omega = omega
        tank.velocity = vel
        return status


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


__all__ = ['Tank', 'TankDriver', 'TankWalls', 'DriveStatus', 'clamp_norm', 'polyhedron',
           'max_wall_speed', 'safe_norm']
