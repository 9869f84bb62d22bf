"""The message classes of one backend (rclpy or rosbags), injected into every adapter."""
from __future__ import annotations

import array
import dataclasses
import functools
import gc
import importlib
import inspect
import sys
from collections import deque
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from itertools import repeat
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from .errors import AdapterError

__all__ = ['Backend', 'MessageTypes', 'rclpy_types', 'rosbags_types']

Backend = Literal['rclpy', 'rosbags']

#: numpy dtype -> ``array.array`` typecode used by rclpy for primitive sequences.
_TYPECODES: dict[np.dtype[Any], str] = {
    np.dtype(np.int8): 'b',
    np.dtype(np.uint8): 'B',
    np.dtype(np.int16): 'h',
    np.dtype(np.uint16): 'H',
    np.dtype(np.int32): 'i',
    np.dtype(np.uint32): 'I',
    np.dtype(np.int64): 'q',
    np.dtype(np.uint64): 'Q',
    np.dtype(np.float32): 'f',
    np.dtype(np.float64): 'd',
}


@dataclass(frozen=True)
class MessageTypes:
    """Message classes of one backend plus the few operations that differ between backends.

    Adapters never import a message module: they receive a ``MessageTypes`` and build every
    message through it, passing every field by keyword. The two backends differ in how
    primitive arrays are held: rclpy wants ``array.array`` assigned after construction (the
    fast path; a list or a constructor argument is converted element by element), rosbags
    dataclasses have no defaults and want numpy arrays in the constructor. :meth:`construct`
    and :meth:`uint8_array` hide that difference.

    Attributes:
        backend: ``'rclpy'`` or ``'rosbags'``.
        Header: ``std_msgs/msg/Header``.
        Time: ``builtin_interfaces/msg/Time``.
        Duration: ``builtin_interfaces/msg/Duration``.
        PointCloud2: ``sensor_msgs/msg/PointCloud2``.
        PointField: ``sensor_msgs/msg/PointField``.
        Marker: ``visualization_msgs/msg/Marker``.
        MarkerArray: ``visualization_msgs/msg/MarkerArray``.
        Point: ``geometry_msgs/msg/Point``.
        Pose: ``geometry_msgs/msg/Pose``.
        Quaternion: ``geometry_msgs/msg/Quaternion``.
        Vector3: ``geometry_msgs/msg/Vector3``.
        Twist: ``geometry_msgs/msg/Twist``.
        PoseStamped: ``geometry_msgs/msg/PoseStamped``.
        ColorRGBA: ``std_msgs/msg/ColorRGBA``.
        CompressedImage: ``sensor_msgs/msg/CompressedImage`` (``Marker.texture``), or None
            when the distribution's Marker has no texture (before Iron).
        MeshFile: ``visualization_msgs/msg/MeshFile`` (``Marker.mesh_file``), or None.
        UVCoordinate: ``visualization_msgs/msg/UVCoordinate``, or None.
        typestore: the rosbags typestore (serialisation); None for rclpy.
    """

    backend: Backend
    Header: Any
    Time: Any
    Duration: Any
    PointCloud2: Any
    PointField: Any
    Marker: Any
    MarkerArray: Any
    Point: Any
    Pose: Any
    Quaternion: Any
    Vector3: Any
    Twist: Any
    PoseStamped: Any
    ColorRGBA: Any
    CompressedImage: Any = None
    MeshFile: Any = None
    UVCoordinate: Any = None
    typestore: Any = None

    # -- primitive arrays -------------------------------------------------------------------

    def uint8_array(self, data: bytes | bytearray | memoryview | ArrayLike) -> Any:
        """Return ``data`` as the container this backend wants for a ``uint8[]`` field.

        Args:
            data: raw bytes, or an array-like of values in 0..255 (a numpy array is used
                byte for byte after a cast to uint8).

        Returns:
            ``array.array('B')`` filled with ``frombytes`` (rclpy), or a 1-D ``numpy.uint8``
            array (rosbags; shares memory with a contiguous uint8 numpy argument).
        """
        return self.primitive_array(data, np.uint8)

    def uint8_buffer(self, nbytes: int) -> tuple[Any, np.ndarray]:
        """A zeroed ``uint8[]`` field container of ``nbytes`` and a writable numpy view of it.

        Filling the view fills the field: no copy of a finished buffer into the container
        (for a 2 MB cloud the copy and its fresh pages were a third of building the message).

        Returns:
            (container, view): ``array.array('B')`` (rclpy) or a numpy uint8 array (rosbags,
            then view is container), and (nbytes,) uint8 over the same memory.
        """
        if self.backend == 'rosbags':
            buf = np.zeros(nbytes, np.uint8)
            return buf, buf
        out = array.array('B', b'\0') * nbytes
        return out, np.frombuffer(out, np.uint8)

    def primitive_array(self, values: bytes | bytearray | memoryview | ArrayLike,
                        dtype: Any) -> Any:
        """Return ``values`` as the container this backend wants for a primitive sequence.

        Args:
            values: raw bytes (native-endian elements of ``dtype``) or an array-like.
            dtype: numpy dtype of the field (e.g. ``np.float32`` for ``float32[]``).

        Returns:
            ``array.array`` of the matching typecode (rclpy) or a 1-D numpy array (rosbags).

        Raises:
            AdapterError: ``dtype`` is not a fixed-size numeric ROS primitive.
        """
        dt = np.dtype(dtype)
        if dt not in _TYPECODES:
            supported = sorted(map(str, _TYPECODES))
            msg = f'no ROS primitive array for dtype {dt}; use one of {supported}'
            raise AdapterError(msg)
        if isinstance(values, (bytes, bytearray, memoryview)):
            flat = np.frombuffer(values, dtype=dt)
            if self.backend == 'rosbags':
                flat = flat.copy()  # own, writable memory
        else:
            flat = np.ascontiguousarray(values, dtype=dt).reshape(-1)
        if self.backend == 'rosbags':
            return flat
        out = array.array(_TYPECODES[dt])
        out.frombytes(flat.view(np.uint8))
        return out

    def construct(self, cls: Any, arrays: Mapping[str, Any] | None = None, **fields: Any) -> Any:
        """Build a message whose primitive-array fields are given in this backend's container.

        Args:
            cls: the message class (an attribute of this object).
            arrays: array field name -> value from :meth:`uint8_array` /
                :meth:`primitive_array`; passed to the constructor for rosbags, assigned after
                construction for rclpy (the fast path).
            **fields: every other field, by keyword.

        Returns:
            The message.
        """
        arrays = arrays or {}
        if self.backend == 'rosbags':
            return cls(**fields, **arrays)
        msg = cls(**fields)
        for name, value in arrays.items():
            setattr(msg, name, value)
        return msg

    # -- lists of small messages --------------------------------------------------------------

    def bulk(self, cls: Any, names: Sequence[str], values: ArrayLike) -> list[Any]:
        """Build one flat message per row of ``values`` (e.g. Points or ColorRGBAs), fast.

        This is the hot path of big SPHERE_LIST markers. Rows become Python floats once
        (``ndarray.tolist``) and objects are created with the garbage collector paused.
        rclpy: objects are allocated with ``object.__new__`` and their ``__slots__`` filled by
        the slot descriptors in C-level ``map`` loops, bypassing the generated ``__init__``
        and property setters (about 3x faster); used only when the class's slots are exactly
        ``_<name>`` plus ``_check_fields``, otherwise keyword construction. rosbags: the
        dataclass is called positionally through ``map`` when its field order is exactly
        ``names`` (checked once per class), otherwise by keyword.

        Args:
            cls: class whose fields are exactly ``names``, all float (Point, ColorRGBA...).
            names: field names, in the order of the columns of ``values``.
            values: (N, len(names)) numbers; converted to float64.

        Returns:
            List of N messages.

        Raises:
            AdapterError: ``values`` does not have shape (N, len(names)).
        """
        arr = np.asarray(values, dtype=np.float64)
        if arr.ndim != 2 or arr.shape[1] != len(names):
            msg = (f'bulk {_short_name(cls)}: values must have shape (N, {len(names)}), '
                   f'got {arr.shape}')
            raise AdapterError(msg)
        n = arr.shape[0]
        columns = arr.T.tolist()
        names = tuple(names)
        with _gc_paused():
            if self.backend == 'rclpy' and _slots_fast_path(cls, names):
                objs = list(map(object.__new__, repeat(cls, n)))
                for name, column in zip(names, columns, strict=True):
                    deque(map(getattr(cls, '_' + name).__set__, objs, column), maxlen=0)
                check = _rclpy_check_fields_default(cls)
                deque(map(cls._check_fields.__set__, objs, repeat(check, n)), maxlen=0)
                return objs
            if self.backend == 'rosbags' and _positional_fast_path(cls, names):
                return list(map(cls, *columns))
            return [cls(**dict(zip(names, row, strict=True))) for row in arr.tolist()]

    # -- names and serialisation --------------------------------------------------------------

    def typename(self, msg_or_cls: Any) -> str:
        """Return the ROS 2 type name of a message or class (``'sensor_msgs/msg/PointCloud2'``).

        Args:
            msg_or_cls: a message of this backend, or its class.

        Returns:
            ``'<package>/msg/<Name>'``.
        """
        cls = msg_or_cls if isinstance(msg_or_cls, type) else type(msg_or_cls)
        msgtype = getattr(cls, '__msgtype__', None)
        if isinstance(msgtype, str):
            return msgtype
        return f"{cls.__module__.split('.')[0]}/msg/{cls.__name__}"

    def serialize(self, msg: Any) -> bytes:
        """Serialise a message to CDR bytes (little endian, with the 4-byte encapsulation header).

        Args:
            msg: a message of this backend.

        Returns:
            The CDR bytes. Equal messages give the same bytes with both backends except at
            alignment padding: rclpy's ``serialize_message`` (rmw_serialize) leaves padding
            uninitialised, rosbags writes zeros; decoders ignore it.
        """
        if self.backend == 'rosbags':
            return bytes(self.typestore.serialize_cdr(msg, self.typename(msg)))
        from rclpy.serialization import serialize_message
        return serialize_message(msg)

    def message_class(self, msgtype: str) -> Any:
        """The class of ROS type ``msgtype`` ('pkg/msg/Name') in this backend, also for types
        that are not attributes of this object (imported by name for rclpy)."""
        if self.backend == 'rosbags':
            return self.typestore.types[msgtype]
        pkg, kind, name = msgtype.split('/')
        return getattr(importlib.import_module(f'{pkg}.{kind}'), name)

    def deserialize(self, data: bytes | memoryview, cls: Any) -> Any:
        """Deserialise CDR bytes into a message of class ``cls`` of this backend.

        Args:
            data: CDR bytes (with the encapsulation header).
            cls: the message class (an attribute of this object).

        Returns:
            The message.
        """
        if self.backend == 'rosbags':
            return self.typestore.deserialize_cdr(bytes(data), self.typename(cls))
        from rclpy.serialization import deserialize_message
        return deserialize_message(bytes(data), cls)


@contextmanager
def _gc_paused() -> Iterator[None]:
    """Pause the cyclic garbage collector while many small acyclic objects are allocated."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


def _short_name(cls: Any) -> str:
    return getattr(cls, '__name__', repr(cls))


@functools.cache
def _slots_fast_path(cls: Any, names: tuple[str, ...]) -> bool:
    """Tell whether an rclpy class can be filled through its slot descriptors."""
    slots = getattr(cls, '__slots__', None)
    if slots is None or set(slots) != {'_' + n for n in names} | {'_check_fields'}:
        return False
    return all(inspect.ismemberdescriptor(getattr(cls, s, None)) for s in slots)


@functools.cache
def _rclpy_check_fields_default(cls: Any) -> bool:
    """Return the value rclpy's generated ``__init__`` would give ``_check_fields``."""
    module = sys.modules.get(cls.__module__)
    return getattr(module, 'ros_python_check_fields', '') == '1'


@functools.cache
def _positional_fast_path(cls: Any, names: tuple[str, ...]) -> bool:
    """Tell whether a rosbags dataclass's fields start with ``names``, the rest defaulted.

    (rosbags declares ``__msgtype__`` with a string ``ClassVar`` annotation, which
    ``dataclasses`` sees as a trailing field with a default.)
    """
    if not dataclasses.is_dataclass(cls):
        return False
    fields = dataclasses.fields(cls)
    rest = fields[len(names):]
    return tuple(f.name for f in fields[:len(names)]) == names and all(
        f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
        for f in rest)


def rclpy_types() -> MessageTypes:
    """Return the rclpy (rosidl-generated) message classes.

    The message modules are imported here, not when :mod:`msg_adapters` is imported.

    Returns:
        A :class:`MessageTypes` with ``backend='rclpy'``.
    """
    return _rclpy_types()


@functools.lru_cache(maxsize=1)
def _rclpy_types() -> MessageTypes:
    from builtin_interfaces.msg import Duration, Time
    from geometry_msgs.msg import Point, Pose, PoseStamped, Quaternion, Twist, Vector3
    from sensor_msgs.msg import CompressedImage, PointCloud2, PointField
    from std_msgs.msg import ColorRGBA, Header
    from visualization_msgs.msg import Marker, MarkerArray

    try:
        from visualization_msgs.msg import MeshFile, UVCoordinate
    except ImportError:  # distributions before Iron
        MeshFile = UVCoordinate = None  # noqa: N806
    has_texture = 'texture' in Marker.get_fields_and_field_types()
    return MessageTypes(
        backend='rclpy', Header=Header, Time=Time, Duration=Duration,
        PointCloud2=PointCloud2, PointField=PointField, Marker=Marker,
        MarkerArray=MarkerArray, Point=Point, Pose=Pose, Quaternion=Quaternion,
        Vector3=Vector3, Twist=Twist, PoseStamped=PoseStamped, ColorRGBA=ColorRGBA,
        CompressedImage=CompressedImage if has_texture else None,
        MeshFile=MeshFile if has_texture else None,
        UVCoordinate=UVCoordinate if has_texture else None,
        typestore=None,
    )


def rosbags_types(typestore: Any = None) -> MessageTypes:
    """Return the rosbags message classes of a typestore.

    Args:
        typestore: a ``rosbags.typesys`` typestore; default
            ``get_typestore(Stores.ROS2_JAZZY)`` (created once and cached).

    Returns:
        A :class:`MessageTypes` with ``backend='rosbags'``.
    """
    if typestore is None:
        typestore = _default_typestore()
    return _rosbags_types(typestore)


@functools.lru_cache(maxsize=1)
def _default_typestore() -> Any:
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


@functools.lru_cache(maxsize=8)
def _rosbags_types(typestore: Any) -> MessageTypes:
    t = typestore.types
    marker = t['visualization_msgs/msg/Marker']
    has_texture = 'texture' in {f.name for f in dataclasses.fields(marker)}
    return MessageTypes(
        backend='rosbags',
        Header=t['std_msgs/msg/Header'],
        Time=t['builtin_interfaces/msg/Time'],
        Duration=t['builtin_interfaces/msg/Duration'],
        PointCloud2=t['sensor_msgs/msg/PointCloud2'],
        PointField=t['sensor_msgs/msg/PointField'],
        Marker=marker,
        MarkerArray=t['visualization_msgs/msg/MarkerArray'],
        Point=t['geometry_msgs/msg/Point'],
        Pose=t['geometry_msgs/msg/Pose'],
        Quaternion=t['geometry_msgs/msg/Quaternion'],
        Vector3=t['geometry_msgs/msg/Vector3'],
        Twist=t['geometry_msgs/msg/Twist'],
        PoseStamped=t['geometry_msgs/msg/PoseStamped'],
        ColorRGBA=t['std_msgs/msg/ColorRGBA'],
        CompressedImage=t.get('sensor_msgs/msg/CompressedImage') if has_texture else None,
        MeshFile=t.get('visualization_msgs/msg/MeshFile') if has_texture else None,
        UVCoordinate=t.get('visualization_msgs/msg/UVCoordinate') if has_texture else None,
        typestore=typestore,
    )
