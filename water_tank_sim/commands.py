"""Input messages -> validated simulator inputs, one rule for the node, `water-tank view`,
re-simulation and the soak's predictions."""

from __future__ import annotations

from typing import Any

import numpy as np

import msg_adapters as ma

from .errors import InputError
from .tank import TankDriver


def pose_target(msg: Any, world_frame: str, driver: TankDriver,
                max_travel: float) -> tuple[np.ndarray, np.ndarray, bool]:
    """The target of a ``tank/pose_cmd`` PoseStamped, if the tank may go there.

    Args:
        msg: the PoseStamped (either backend); its header.frame_id must be ``world_frame``
            (there is no tf to transform another frame).
        world_frame: the world frame's name (the node's ``frame_id``).
        driver: the tank's driver (its home is where max_travel is measured from).
        max_travel: how far the tank centre may be from home [m] (cfg.max_travel).

    Returns:
        ``(position, q, normalised)``: (3,) [m, world], (4,) unit quaternion x, y, z, w
        (tank -> world), and True if the message's quaternion was not unit.

    Raises:
        InputError: another frame, a NaN or infinite value, a zero quaternion, or a position
            farther than ``max_travel`` from home.
    """
    frame = getattr(getattr(msg, 'header', None), 'frame_id', None)
    if frame != world_frame:
        text = (f'tank/pose_cmd: header.frame_id {frame!r} is not the world frame '
                f'{world_frame!r} (there is no tf here to transform it); ignored')
        raise InputError(text)
    try:
        pos, q, normalised = ma.pose_from_msg(getattr(msg, 'pose', None), 'tank/pose_cmd')
    except ma.InputError as exc:
        raise InputError(str(exc)) from None
    try:
        driver.check_pose(pos, max_travel)
    except InputError as exc:
        raise InputError(f'tank/pose_cmd: {exc}') from None
    return pos, q, normalised


def spawn_cloud_arrays(msg: Any) -> tuple[np.ndarray, np.ndarray | None]:
    """The particles of a ``spawn_cloud`` PointCloud2: positions (k, 3) [m, tank frame] and
    velocities (k, 3) [m/s] when it has vx, vy, vz (else None).

    Raises:
        InputError: a malformed cloud, missing x/y/z, or a NaN or infinite value; the message
            starts with 'spawn_cloud:'.
    """
    try:
        cols = ma.cloud_to_arrays(msg, required=('x', 'y', 'z'))
    except (ma.CloudError, ma.InputError) as exc:
        text = str(exc)
        if not text.startswith('spawn_cloud'):
            text = f'spawn_cloud: {text}; cloud ignored'
        raise InputError(text) from None
    pos = np.stack([cols['x'], cols['y'], cols['z']], axis=1)
    vel = None
    if all(k in cols for k in ('vx', 'vy', 'vz')):
        vel = np.stack([cols['vx'], cols['vy'], cols['vz']], axis=1)
    if not np.all(np.isfinite(pos)) or (vel is not None and not np.all(np.isfinite(vel))):
        raise InputError('spawn_cloud: NaN or inf in x/y/z/vx/vy/vz; cloud ignored')
    return pos, vel


__all__ = ['pose_target', 'spawn_cloud_arrays']
