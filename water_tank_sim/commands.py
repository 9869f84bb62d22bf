"""Tank command messages -> validated targets, one rule for the node and `water-tank view`."""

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


__all__ = ['pose_target']
