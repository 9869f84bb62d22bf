"""Client messages on the input topics -> messages of either backend (rclpy or rosbags)."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from typing import Any

import msg_adapters as ma

# The topics a Foxglove client may publish on: node key -> (message type, rejection kind).
INPUT_TOPICS: dict[str, tuple[str, str]] = {
    'tank/orientation': ('geometry_msgs/msg/Quaternion', 'orientation'),
    'tank/cmd_vel': ('geometry_msgs/msg/Twist', 'cmd_vel'),
    'tank/pose_cmd': ('geometry_msgs/msg/PoseStamped', 'pose_cmd'),
    'spawn': ('geometry_msgs/msg/Point', 'spawn'),
}
# The services offered to Foxglove clients: node name -> std_srvs type.
SERVICES: dict[str, str] = {
    'reset': 'std_srvs/srv/Empty',
    'pause': 'std_srvs/srv/SetBool',
    'step': 'std_srvs/srv/Trigger',
    'spawn_block': 'std_srvs/srv/Trigger',
}


class DecodeError(ma.InputError):
    """A client message that is not a message of its topic's type."""


def _num(obj: dict[str, Any], key: str, what: str, default: float = 0.0) -> float:
    value = obj.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        text = f'{what}: JSON field {key!r} must be a finite number, got {value!r}; ignored'
        raise DecodeError(text)
    return float(value)


def _vec(types: ma.MessageTypes, obj: Any, what: str) -> Any:
    if not isinstance(obj, dict):
        text = f'{what}: expected a JSON object with x, y, z; ignored'
        raise DecodeError(text)
    return types.Vector3(x=_num(obj, 'x', what), y=_num(obj, 'y', what), z=_num(obj, 'z', what))


def _obj(obj: dict[str, Any], key: str, what: str) -> dict[str, Any]:
    value = obj.get(key, {})
    if not isinstance(value, dict):
        text = f'{what}: JSON field {key!r} must be an object, got {value!r}; ignored'
        raise DecodeError(text)
    return value


def _int(obj: dict[str, Any], key: str, what: str, lo: int, hi: int) -> int:
    value = obj.get(key, 0)
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        text = f'{what}: JSON field {key!r} must be an integer in [{lo}, {hi}], got {value!r}'
        raise DecodeError(text + '; ignored')
    return value


def _header(types: ma.MessageTypes, obj: dict[str, Any], what: str) -> Any:
    """A Header from {"frame_id": .., "stamp": {"sec": .., "nanosec": ..}} (all optional; an
    absent frame_id is '', which a frame check then refuses)."""
    frame = obj.get('frame_id', '')
    if not isinstance(frame, str):
        text = f"{what}: JSON field 'frame_id' must be a string, got {frame!r}; ignored"
        raise DecodeError(text)
    stamp = _obj(obj, 'stamp', what)
    nano = 'nsec' if 'nsec' in stamp and 'nanosec' not in stamp else 'nanosec'  # ROS 1 spelling
    return types.Header(frame_id=frame, stamp=types.Time(
        sec=_int(stamp, 'sec', what, -2**31, 2**31 - 1),
        nanosec=_int(stamp, nano, what, 0, 999_999_999)))


def _pose_stamped(types: ma.MessageTypes, obj: dict[str, Any], what: str) -> Any:
    pose = _obj(obj, 'pose', what)
    p, o = _obj(pose, 'position', what), _obj(pose, 'orientation', what)
    position = types.Point(x=_num(p, 'x', what), y=_num(p, 'y', what), z=_num(p, 'z', what))
    orientation = types.Quaternion(x=_num(o, 'x', what), y=_num(o, 'y', what),
                                   z=_num(o, 'z', what), w=_num(o, 'w', what, 1.0))
    return types.PoseStamped(header=_header(types, _obj(obj, 'header', what), what),
                             pose=types.message_class('geometry_msgs/msg/Pose')(
                                 position=position, orientation=orientation))


def from_json(types: ma.MessageTypes, msgtype: str, data: bytes, what: str) -> Any:
    """A Quaternion, Twist, Point or PoseStamped from its JSON form ({"x": .., "y": .., ...};
    a PoseStamped as {"header": {"frame_id": ..}, "pose": {"position": .., "orientation": ..}}).

    Raises:
        DecodeError: not JSON, or a field that is not a finite number.
    """
    try:
        obj = json.loads(data)
    except (UnicodeDecodeError, ValueError) as exc:
        text = f'{what}: not valid JSON ({exc}); ignored'
        raise DecodeError(text) from None
    if not isinstance(obj, dict):
        text = f'{what}: expected a JSON object; ignored'
        raise DecodeError(text)
    if msgtype == 'geometry_msgs/msg/Quaternion':
        return types.Quaternion(x=_num(obj, 'x', what), y=_num(obj, 'y', what),
                                z=_num(obj, 'z', what), w=_num(obj, 'w', what, 1.0))
    if msgtype == 'geometry_msgs/msg/PoseStamped':
        return _pose_stamped(types, obj, what)
    if msgtype == 'geometry_msgs/msg/Point':
        return types.Point(x=_num(obj, 'x', what), y=_num(obj, 'y', what),
                           z=_num(obj, 'z', what))
    zero = {'x': 0.0, 'y': 0.0, 'z': 0.0}
    return types.Twist(linear=_vec(types, obj.get('linear', zero), f'{what} linear'),
                       angular=_vec(types, obj.get('angular', zero), f'{what} angular'))


def decode(types: ma.MessageTypes, deserialize: Callable[[bytes, str], Any], key: str,
           encoding: str, data: bytes) -> Any:
    """The message a client published on input `key`.

    Args:
        types: the owner's message classes.
        deserialize: (CDR bytes, type name) -> message of the owner's backend.
        key: an INPUT_TOPICS key.
        encoding: 'cdr' or 'json'.
        data: the payload.

    Raises:
        DecodeError: the payload is not a message of the topic's type.
    """
    msgtype = INPUT_TOPICS[key][0]
    if encoding == 'json':
        return from_json(types, msgtype, data, key)
    try:
        return deserialize(data, msgtype)
    except Exception as exc:  # noqa: BLE001 - any decoder failure is a malformed message
        text = f'{key}: malformed CDR {msgtype} from a Foxglove client ({exc}); ignored'
        raise DecodeError(text) from None


__all__ = ['INPUT_TOPICS', 'SERVICES', 'DecodeError', 'decode', 'from_json']
