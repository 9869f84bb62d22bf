"""Validated geometry_msgs <-> numpy conversions (points, vectors, quaternions, twists, poses)."""
from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .errors import InputError
from .types import MessageTypes

__all__ = [
    'NORMALISE_TOLERANCE', 'ZERO_NORM', 'point_from_msg', 'pose', 'pose_from_msg',
    'pose_stamped', 'quaternion_from_msg', 'quaternion_from_xyzw', 'safe_norm',
    'twist_from_msg', 'vector3_from_msg', 'wrench_stamped',
]

#: Quaternions with a norm below this are rejected (no meaningful rotation).
ZERO_NORM = 1e-9
#: ``| |q| - 1 |`` above this reports the quaternion as normalised (worth a warning).
NORMALISE_TOLERANCE = 1e-6


def _finite(values: np.ndarray, labels: str, what: str, suffix: str) -> None:
    """Raise InputError naming the first NaN or infinite component."""
    bad = ~np.isfinite(values)
    if bad.any():
        i = int(np.argmax(bad))
        kind = 'NaN' if np.isnan(values[i]) else 'infinite'
        msg = f'{what}: {labels[i]} is {kind}{suffix}'
        raise InputError(msg)


def _xyz(msg: Any, what: str, suffix: str = '; ignored') -> np.ndarray:
    try:
        values = np.array([msg.x, msg.y, msg.z], dtype=np.float64)
    except (AttributeError, TypeError, ValueError) as exc:
        text = f'{what}: expected a message with numeric x, y, z ({exc}){suffix}'
        raise InputError(text) from exc
    _finite(values, 'xyz', what, suffix)
    return values


def quaternion_from_xyzw(q: ArrayLike, what: str = 'quaternion',
                         suffix: str = '') -> tuple[np.ndarray, bool]:
    """Validate and normalise a quaternion given as 4 numbers.

    Args:
        q: (4,) x, y, z, w (scalar last, the ROS order).
        what: prefix of error messages, e.g. ``'tank/orientation'``.
        suffix: appended to error messages (``'; ignored'`` for rejected input messages).

    Returns:
        ``(q, was_normalised)``: (4,) float64 unit quaternion x, y, z, w, and whether the
        input's norm differed from 1 by more than :data:`NORMALISE_TOLERANCE` (the caller may
        warn about it).

    Raises:
        InputError: wrong shape, NaN or inf component, or norm < :data:`ZERO_NORM`.
    """
    arr = np.asarray(q, dtype=np.float64)
    if arr.shape != (4,):
        msg = f'{what}: quaternion needs 4 components x, y, z, w, got shape {arr.shape}{suffix}'
        raise InputError(msg)
    _finite(arr, 'xyzw', what, suffix)
    norm = safe_norm(arr)
    if norm < ZERO_NORM:
        msg = f'{what}: quaternion has zero norm{suffix}'
        raise InputError(msg)
    # Divided by its largest component first: a finite quaternion whose squared norm overflows
    # (any component above ~1.3e154) still normalises exactly.
    with np.errstate(over='ignore'):  # an overflowing square takes the scaled path below
        plain = float(np.sqrt(np.dot(arr, arr)))
    if np.isfinite(plain):  # the plain formula, so ordinary quaternions round as they always did
        return arr / plain, abs(norm - 1.0) > NORMALISE_TOLERANCE
    unit = arr / float(np.max(np.abs(arr)))
    return unit / float(np.sqrt(np.dot(unit, unit))), abs(norm - 1.0) > NORMALISE_TOLERANCE


def safe_norm(v: ArrayLike) -> float:
    """Euclidean norm of a finite vector without overflow: inf only if the norm itself is
    beyond float64 (sqrt(n) * 1.8e308), never because its square is."""
    arr = np.asarray(v, dtype=np.float64)
    scale = float(np.max(np.abs(arr))) if arr.size else 0.0
    if scale == 0.0 or not np.isfinite(scale):
        return scale
    unit = arr / scale
    return scale * float(np.sqrt(np.dot(unit.ravel(), unit.ravel())))


def quaternion_from_msg(msg: Any, what: str = 'quaternion') -> tuple[np.ndarray, bool]:
    """Convert a ``geometry_msgs/msg/Quaternion`` to a unit numpy quaternion.

    A non-unit quaternion is normalised rather than rejected; the flag tells the caller so
    it can warn once.

    Args:
        msg: the quaternion message (either backend).
        what: prefix of error messages, e.g. ``'tank/orientation'``.

    Returns:
        ``(q, was_normalised)``: (4,) float64 x, y, z, w with unit norm, and True when the
        input's norm was off 1 by more than :data:`NORMALISE_TOLERANCE`.

    Raises:
        InputError: NaN/inf component or zero norm, e.g.
            ``'tank/orientation: quaternion has zero norm; ignored'``.
    """
    try:
        values = [msg.x, msg.y, msg.z, msg.w]
    except AttributeError as exc:
        text = f'{what}: expected a quaternion message with x, y, z, w ({exc}); ignored'
        raise InputError(text) from exc
    return quaternion_from_xyzw(values, what, '; ignored')


def vector3_from_msg(msg: Any, what: str = 'vector') -> np.ndarray:
    """Convert a ``geometry_msgs/msg/Vector3`` to numpy.

    Args:
        msg: the vector (either backend), units those of the field (m, m/s, m/s^2...).
        what: prefix of error messages.

    Returns:
        (3,) float64 x, y, z.

    Raises:
        InputError: a NaN or infinite component, e.g. ``'gravity: y is NaN; ignored'``.
    """
    return _xyz(msg, what)


def point_from_msg(msg: Any, what: str = 'point') -> np.ndarray:
    """Convert a ``geometry_msgs/msg/Point`` to numpy.

    Args:
        msg: the point (either backend) [m, in the frame of its header].
        what: prefix of error messages.

    Returns:
        (3,) float64 x, y, z [m].

    Raises:
        InputError: a NaN or infinite component.
    """
    return _xyz(msg, what)


def twist_from_msg(msg: Any, what: str = 'twist') -> tuple[np.ndarray, np.ndarray]:
    """Convert a ``geometry_msgs/msg/Twist`` to numpy.

    Args:
        msg: the twist (either backend).
        what: prefix of error messages (``'.linear'``/``'.angular'`` is appended).

    Returns:
        ``(linear, angular)``: (3,) float64 [m/s] and (3,) float64 [rad/s].

    Raises:
        InputError: a NaN or infinite component.
    """
    return _xyz(msg.linear, f'{what}.linear'), _xyz(msg.angular, f'{what}.angular')


def pose(types: MessageTypes, position: ArrayLike, orientation_xyzw: ArrayLike,
         what: str = 'pose') -> Any:
    """Build a ``geometry_msgs/msg/Pose``; the quaternion is normalised.

    Args:
        types: message classes of the backend.
        position: (3,) x, y, z [m].
        orientation_xyzw: (4,) quaternion x, y, z, w (any non-zero norm).
        what: prefix of error messages.

    Returns:
        The pose.

    Raises:
        InputError: non-finite values, wrong shapes or a zero quaternion.
    """
    p = np.asarray(position, dtype=np.float64)
    if p.shape != (3,):
        msg = f'{what}: position must have 3 components x, y, z, got shape {p.shape}'
        raise InputError(msg)
    _finite(p, 'xyz', f'{what}/position', '')
    q, _ = quaternion_from_xyzw(orientation_xyzw, f'{what}/orientation')
    x, y, z = (float(v) for v in p)
    qx, qy, qz, qw = (float(v) for v in q)
    return types.Pose(
        position=types.Point(x=x, y=y, z=z),
        orientation=types.Quaternion(x=qx, y=qy, z=qz, w=qw),
    )


def pose_stamped(types: MessageTypes, header: Any, position: ArrayLike,
                 orientation_xyzw: ArrayLike) -> Any:
    """Build a ``geometry_msgs/msg/PoseStamped``.

    Args:
        types: message classes of the backend.
        header: header whose ``frame_id`` the pose is expressed in.
        position: (3,) x, y, z [m, header frame].
        orientation_xyzw: (4,) quaternion x, y, z, w; normalised.

    Returns:
        The stamped pose.

    Raises:
        InputError: non-finite values, wrong shapes or a zero quaternion.
    """
    return types.PoseStamped(header=header, pose=pose(types, position, orientation_xyzw))


def pose_from_msg(msg: Any, what: str = 'pose') -> tuple[np.ndarray, np.ndarray, bool]:
    """Convert a ``geometry_msgs/msg/Pose`` to numpy.

    Args:
        msg: the pose (either backend) [m, in the frame of its header].
        what: prefix of error messages, e.g. ``'tank/pose_cmd'``.

    Returns:
        ``(position, q, was_normalised)``: (3,) float64 [m], (4,) float64 unit quaternion
        x, y, z, w, and True when the quaternion's norm was off 1 (see quaternion_from_msg).

    Raises:
        InputError: a NaN or infinite component, or a zero quaternion.
    """
    try:
        position, orientation = msg.position, msg.orientation
    except AttributeError as exc:
        text = f'{what}: expected a pose with position and orientation ({exc}); ignored'
        raise InputError(text) from exc
    p = _xyz(position, f'{what}.position')
    q, normalised = quaternion_from_msg(orientation, f'{what}.orientation')
    return p, q, normalised


def wrench_stamped(types: MessageTypes, header: Any, force: ArrayLike,
                   torque: ArrayLike) -> Any:
    """Build a ``geometry_msgs/msg/WrenchStamped``.

    Args:
        types: message classes of the backend.
        header: header whose ``frame_id`` the wrench is expressed in (axes and moment point).
        force: (3,) [N]; torque: (3,) [N m].

    Returns:
        The stamped wrench.
    """
    cls = types.message_class('geometry_msgs/msg/WrenchStamped')
    vec = types.message_class('geometry_msgs/msg/Vector3')
    wrench = types.message_class('geometry_msgs/msg/Wrench')
    fx, fy, fz = (float(v) for v in force)
    tx, ty, tz = (float(v) for v in torque)
    return cls(header=header, wrench=wrench(force=vec(x=fx, y=fy, z=fz),
                                            torque=vec(x=tx, y=ty, z=tz)))
