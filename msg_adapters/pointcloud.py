"""PointCloud2 <-> numpy columns, vectorised, with a packed colour both RViz2 and Foxglove read.

Layout written by :func:`cloud_from_arrays`: ``height`` 1, ``width`` N, little endian
(``is_bigendian`` False), one PointField per column in the given order, ``count`` 1. Each
field starts at the next offset that is a multiple of ``min(size, 4)`` bytes; ``point_step``
is rounded up to a multiple of 4 and ``row_step = point_step * N``. Columns of 4-byte types
are therefore packed back to back (x, y, z, rgb, speed -> offsets 0, 4, 8, 12, 16, point_step
20). Padding bytes are zero. ``is_dense`` is True when every float column is finite (the
packed colour fields ``rgb``/``rgba`` are bit patterns, not values, and are not checked).

Colour convention (field ``rgb``, datatype FLOAT32, bits ``0x00RRGGBB`` little endian, i.e.
bytes B, G, R, 0 in memory):

* RViz2's "RGB8" colour transformer is offered for a field named ``rgb`` or ``rgba`` of
  datatype INT32, UINT32 or FLOAT32; it reinterprets the 4 bytes as a host-order uint32
  and reads r = bits 16-23, g = bits 8-15, b = bits 0-7; alpha is 1 for ``rgb`` and bits
  24-31 for ``rgba``. Source: ros2/rviz, rviz_default_plugins/src/rviz_default_plugins/
  displays/pointcloud/transformers/rgb8_pc_transformer.cpp (``supports`` / ``transform``).
* Foxglove's 3D panel auto-selects, as colour field, the first field whose lower-cased name
  is ``rgb`` or ``rgba`` and then picks colour mode "BGR (packed)" (value ``rgb``, alpha
  from the panel's opacity setting) or "BGRA (packed)" (value ``rgba``, alpha from the top
  byte). In both modes a field of 4 or more bytes is force-read as a little-endian UINT32
  ("overcomes a common problem where the color field data type is set to float32"), decoded
  as ``0xAARRGGBB`` "matching rviz behavior". Sources: foxglove/studio,
  packages/studio-base/src/panels/ThreeDeeRender/renderables/pointExtensionUtils.ts
  (``autoSelectColorField``), .../pointClouds/colors.ts (``getColorBgra``), PointClouds.ts
  (``forceType = PointFieldType.UINT32``), .../pointClouds/fieldReaders.ts
  (``getUint32(offset, true)``).

So both tools decode the same bits; the name ``rgb`` (not ``rgba``) makes both ignore the
top byte and draw opaque points. FLOAT32 is chosen over UINT32 because it is the historical
PCL / ROS layout (``pcl::PointXYZRGB``; PCL's ``fromROSMsg`` matches fields by datatype), so
tools written for PCL-style clouds accept it too. The top byte is left 0: the float32 then
has exponent 0 or 1 (a tiny or subnormal number), never NaN/inf, so ``is_dense`` stays
meaningful and the value survives float32 -> float64 -> float32 round trips bit-exactly
(what :func:`cloud_to_arrays` + :func:`unpack_rgb` do). Use :func:`pack_rgb` /
:func:`unpack_rgb`.
"""
from __future__ import annotations

import array
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .errors import CloudError
from .types import MessageTypes

__all__ = [
    'DATATYPE_NAMES', 'RGB_FIELD', 'cloud_buffer', 'cloud_from_arrays', 'cloud_from_buffer',
    'cloud_layout', 'cloud_to_arrays', 'pack_rgb', 'particle_cloud', 'unpack_rgb',
]

#: sensor_msgs/PointField datatype constants.
INT8, UINT8, INT16, UINT16, INT32, UINT32, FLOAT32, FLOAT64 = range(1, 9)
DATATYPE_NAMES: dict[int, str] = {
    INT8: 'INT8', UINT8: 'UINT8', INT16: 'INT16', UINT16: 'UINT16',
    INT32: 'INT32', UINT32: 'UINT32', FLOAT32: 'FLOAT32', FLOAT64: 'FLOAT64',
}
#: datatype -> little-endian numpy dtype.
_DTYPES: dict[int, np.dtype[Any]] = {
    INT8: np.dtype('<i1'), UINT8: np.dtype('<u1'), INT16: np.dtype('<i2'),
    UINT16: np.dtype('<u2'), INT32: np.dtype('<i4'), UINT32: np.dtype('<u4'),
    FLOAT32: np.dtype('<f4'), FLOAT64: np.dtype('<f8'),
}
#: numpy kind + itemsize -> datatype.
_DATATYPE_OF: dict[str, int] = {f'{dt.kind}{dt.itemsize}': code for code, dt in _DTYPES.items()}

#: Name of the packed colour field (see the module docstring).
RGB_FIELD = 'rgb'
_PARTICLE_FIELDS = ('x', 'y', 'z', RGB_FIELD, 'speed')
_PACKED_COLOUR_FIELDS = frozenset({'rgb', 'rgba'})


# -- colour ----------------------------------------------------------------------------------

def pack_rgb(rgb: ArrayLike, *, as_float: bool = True) -> np.ndarray:
    """Pack 8-bit colours into the ``rgb`` field value (bits ``0x00RRGGBB``).

    Args:
        rgb: (N, 3) red, green, blue in 0..255 (uint8, or integers in range).
        as_float: return the float32 view of the bits (the FLOAT32 ``rgb`` field) instead of
            the uint32 value.

    Returns:
        (N,) float32 (default) or uint32.

    Raises:
        CloudError: wrong shape, float input (ambiguous 0..1 vs 0..255) or values out of range.
    """
    arr = np.asarray(rgb)
    if arr.ndim != 2 or arr.shape[1] != 3:
        msg = f'rgb: expected shape (N, 3) red, green, blue, got {arr.shape}'
        raise CloudError(msg)
    if arr.dtype != np.uint8:
        if arr.dtype.kind not in 'iu':
            msg = (f'rgb: expected uint8 0..255, got dtype {arr.dtype}; scale 0..1 floats by '
                   f'255 and cast, or use msg_adapters.colormap')
            raise CloudError(msg)
        if arr.size and (arr.min() < 0 or arr.max() > 255):
            msg = f'rgb: values must be in 0..255, got {arr.min()}..{arr.max()}'
            raise CloudError(msg)
    c = arr.astype(np.uint32)
    packed = (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]
    return packed.view(np.float32) if as_float else packed


def unpack_rgb(packed: ArrayLike) -> np.ndarray:
    """Unpack ``rgb``/``rgba`` field values into 8-bit colours (inverse of :func:`pack_rgb`).

    Args:
        packed: (N,) values as read from the field: float32 bits (float64 from
            :func:`cloud_to_arrays` is first cast back to float32, exactly), or uint32/int32.

    Returns:
        (N, 3) uint8 red, green, blue (the top byte, alpha, is dropped).

    Raises:
        CloudError: not 1-D, or not a numeric dtype.
    """
    arr = np.asarray(packed)
    if arr.ndim != 1:
        msg = f'packed rgb: expected shape (N,), got {arr.shape}'
        raise CloudError(msg)
    if arr.dtype.kind == 'f':
        bits = arr.astype(np.float32).view(np.uint32)
    elif arr.dtype.kind in 'iu':
        bits = (arr.astype(np.int64) & 0xFFFFFFFF).astype(np.uint32)
    else:
        msg = f'packed rgb: expected float32 or uint32 values, got dtype {arr.dtype}'
        raise CloudError(msg)
    out = np.empty((arr.shape[0], 3), dtype=np.uint8)
    out[:, 0] = (bits >> 16) & 0xFF
    out[:, 1] = (bits >> 8) & 0xFF
    out[:, 2] = bits & 0xFF
    return out


# -- building --------------------------------------------------------------------------------

def _datatype_of(name: str, dtype: np.dtype[Any]) -> int:
    code = _DATATYPE_OF.get(f'{dtype.kind}{dtype.itemsize}')
    if code is None:
        hint = {'b': 'uint8', 'f': 'float32', 'i': 'int32 or float64', 'u': 'uint32 or float64'}
        better = hint.get(dtype.kind)
        tail = f'; cast it, e.g. to {better}' if better else ''
        msg = (f'column {name!r}: dtype {dtype} has no PointField datatype (supported: '
               f'float32, float64, int8, uint8, int16, uint16, int32, uint32){tail}')
        raise CloudError(msg)
    return code


def cloud_layout(fields: Iterable[tuple[str, Any]]) -> np.dtype[Any]:
    """The record dtype of one point: named fields, offsets and ``point_step`` (its itemsize)
    as :func:`cloud_from_arrays` lays them out (module docstring).

    Args:
        fields: (name, dtype) in field order; the dtype selects the PointField datatype
            (float32, float64, int8, uint8, int16, uint16, int32, uint32), little endian.

    Raises:
        CloudError: no fields, a bad name or an unsupported dtype.
    """
    names: list[str] = []
    formats: list[np.dtype[Any]] = []
    offsets: list[int] = []
    offset = 0
    for name, dtype in fields:
        if not isinstance(name, str) or not name:
            msg = f'cloud_from_arrays: field names must be non-empty strings, got {name!r}'
            raise CloudError(msg)
        code = _datatype_of(name, np.dtype(dtype))
        size = _DTYPES[code].itemsize
        align = min(size, 4)
        offset = -(-offset // align) * align
        names.append(name)
        formats.append(_DTYPES[code])
        offsets.append(offset)
        offset += size
    if not names:
        msg = 'cloud_from_arrays: at least one column is needed'
        raise CloudError(msg)
    return np.dtype({'names': names, 'formats': formats, 'offsets': offsets,
                     'itemsize': -(-offset // 4) * 4})


def cloud_buffer(types: MessageTypes, layout: np.dtype[Any], n: int) -> tuple[Any, np.ndarray]:
    """The data container of an n-point cloud of ``layout`` (from :func:`cloud_layout`),
    zeroed, and a writable (n * point_step,) uint8 view of it.

    Writing the points through the view (``view.view(layout)``, or wider words for a
    kernel) fills the message's own memory: no copy of a finished array into the
    container. Give both to :func:`cloud_from_buffer`.
    """
    return types.uint8_buffer(layout.itemsize * n)


def cloud_from_buffer(types: MessageTypes, header: Any, data: Any, layout: np.dtype[Any],
                      n: int, is_dense: bool) -> Any:
    """The PointCloud2 of n points of ``layout`` in ``data`` (from :func:`cloud_buffer`,
    filled by the caller).

    Args:
        is_dense: every non-colour float field of every point is finite (the caller checked
            it while writing).
    """
    fields = [
        types.PointField(name=name, offset=layout.fields[name][1],
                         datatype=_datatype_of(name, layout.fields[name][0]), count=1)
        for name in layout.names
    ]
    step = layout.itemsize
    return types.construct(
        types.PointCloud2,
        arrays={'data': data},
        header=header,
        height=1,
        width=n,
        fields=fields,
        is_bigendian=False,
        point_step=step,
        row_step=step * n,
        is_dense=is_dense,
    )


def cloud_from_arrays(types: MessageTypes, header: Any, columns: Mapping[str, ArrayLike]) -> Any:
    """Build an unordered (height 1) PointCloud2 from named columns.

    Args:
        types: message classes of the backend.
        header: header of the cloud; positions are in ``header.frame_id``.
        columns: field name -> (N,) array, in field order. The dtype of each array selects
            the field datatype (float32, float64, int8, uint8, int16, uint16, int32, uint32);
            cast before calling (positions are usually float32 [m]).

    Returns:
        The PointCloud2 (layout in the module docstring), data filled from one numpy
        structured array.

    Raises:
        CloudError: no columns, a bad name, a column not 1-D, unequal lengths or an
            unsupported dtype.
    """
    if not columns:
        msg = 'cloud_from_arrays: at least one column is needed'
        raise CloudError(msg)
    arrays: dict[str, np.ndarray] = {}
    n = -1
    first = ''
    for name, values in columns.items():
        if not isinstance(name, str) or not name:
            msg = f'cloud_from_arrays: field names must be non-empty strings, got {name!r}'
            raise CloudError(msg)
        arr = np.asarray(values)
        if arr.ndim != 1:
            msg = f'column {name!r}: expected shape (N,), got {arr.shape}'
            raise CloudError(msg)
        if n < 0:
            n, first = arr.shape[0], name
        elif arr.shape[0] != n:
            msg = f'column {name!r} has {arr.shape[0]} values but column {first!r} has {n}'
            raise CloudError(msg)
        arrays[name] = arr
    layout = cloud_layout((name, arr.dtype) for name, arr in arrays.items())
    # The points are written straight into the message's data container (zeroed, so padding
    # bytes are 0); each field has its column's dtype, so the column tells if it is finite.
    data, view = cloud_buffer(types, layout, n)
    points = view.view(layout)
    is_dense = True
    for name, arr in arrays.items():
        points[name] = arr
        if is_dense and layout.fields[name][0].kind == 'f' and name not in _PACKED_COLOUR_FIELDS:
            is_dense = bool(np.isfinite(arr).all())
    del points, view  # the container alone holds the bytes now
    return cloud_from_buffer(types, header, data, layout, n, is_dense)


def particle_cloud(types: MessageTypes, header: Any, pos: ArrayLike, *,
                   rgb: ArrayLike | None = None, speed: ArrayLike | None = None,
                   extra: Mapping[str, ArrayLike] | None = None) -> Any:
    """Build the particle PointCloud2: x, y, z, then optional rgb, speed and extra fields.

    Args:
        types: message classes of the backend.
        header: header; positions are in ``header.frame_id``.
        pos: (N, 3) particle centres [m], written as float32 x, y, z.
        rgb: (N, 3) uint8 colours (packed into a FLOAT32 ``rgb`` field, see
            :func:`pack_rgb`), or (N,) values already packed (float32 or uint32).
        speed: (N,) speed [m/s], written as float32 ``speed``.
        extra: more columns appended in order, dtypes kept (e.g. ``vx``/``vy``/``vz``
            float32 [m/s], ``id`` uint32, ``radius`` float32 [m]).

    Returns:
        The PointCloud2.

    Raises:
        CloudError: bad shapes or dtypes, or an ``extra`` name clashing with a standard one.
    """
    p = np.asarray(pos)
    if p.ndim != 2 or p.shape[1] != 3:
        msg = f'pos: expected shape (N, 3), got {p.shape}'
        raise CloudError(msg)
    columns: dict[str, np.ndarray] = {
        'x': p[:, 0].astype(np.float32),
        'y': p[:, 1].astype(np.float32),
        'z': p[:, 2].astype(np.float32),
    }
    if rgb is not None:
        c = np.asarray(rgb)
        if c.ndim == 1 and c.dtype in (np.float32, np.uint32):
            columns[RGB_FIELD] = c.view(np.float32) if c.dtype == np.uint32 else c
        else:
            columns[RGB_FIELD] = pack_rgb(c)
    if speed is not None:
        columns['speed'] = np.asarray(speed, dtype=np.float32)
    for name, values in (extra or {}).items():
        if name in _PARTICLE_FIELDS:
            msg = (f'extra column {name!r} clashes with a standard particle field; standard '
                   f'fields are {list(_PARTICLE_FIELDS)} (pass rgb=/speed= instead)')
            raise CloudError(msg)
        columns[name] = np.asarray(values)
    return cloud_from_arrays(types, header, columns)


# -- reading ---------------------------------------------------------------------------------

def _data_bytes(data: Any) -> np.ndarray:
    """View PointCloud2.data of either backend as a 1-D uint8 array (no copy when possible)."""
    if isinstance(data, np.ndarray):
        if data.dtype.itemsize == 1 and data.dtype.kind in 'iub':
            return np.ascontiguousarray(data).reshape(-1).view(np.uint8)
        msg = f'PointCloud2.data: expected uint8 bytes, got a numpy array of dtype {data.dtype}'
        raise CloudError(msg)
    if isinstance(data, array.array):
        if data.typecode not in 'Bb':
            msg = f"PointCloud2.data: expected array('B'), got array('{data.typecode}')"
            raise CloudError(msg)
        return np.frombuffer(data, dtype=np.uint8)
    if isinstance(data, (bytes, bytearray, memoryview)):
        return np.frombuffer(data, dtype=np.uint8)
    try:
        return np.asarray(list(data), dtype=np.uint8)
    except (TypeError, ValueError, OverflowError) as exc:
        msg = f'PointCloud2.data: expected bytes or 0..255 integers ({exc})'
        raise CloudError(msg) from exc


def cloud_to_arrays(msg: Any, required: Iterable[str] = ('x', 'y', 'z')) -> dict[str, np.ndarray]:
    """Decode a PointCloud2 (either backend) into one numpy array per field, validating it.

    Args:
        msg: the PointCloud2; ``data`` may be a numpy uint8 array (rosbags),
            ``array.array('B')`` (rclpy), bytes, or a list of ints.
        required: field names that must be present (e.g. ``()`` to accept any cloud).

    Returns:
        Field name -> (height * width,) array in row-major point order, a copy: float64
        for FLOAT32/FLOAT64 fields, the native integer dtype of the field's width otherwise.
        An empty cloud (width * height == 0) gives empty arrays.

    Raises:
        CloudError: with a message saying what to fix, when the cloud is big endian, a
            field has an unknown datatype (not 1..8), count > 1 or a duplicate name, a field
            extends past ``point_step`` (or ``point_step`` is 0), ``row_step`` differs from
            ``point_step * width``, ``len(data)`` differs from ``row_step * height``, or a
            required field is missing.
    """
    if bool(msg.is_bigendian):
        text = ('PointCloud2 is_bigendian=True is not supported; publish little-endian '
                'clouds (is_bigendian=False)')
        raise CloudError(text)
    height, width = int(msg.height), int(msg.width)
    point_step, row_step = int(msg.point_step), int(msg.row_step)

    specs: list[tuple[str, int, int]] = []
    for field in msg.fields:
        name, offset = str(field.name), int(field.offset)
        datatype, count = int(field.datatype), int(field.count)
        if any(name == s[0] for s in specs):
            text = f'PointCloud2 field {name!r} appears twice; field names must be unique'
            raise CloudError(text)
        if datatype not in _DTYPES:
            text = (f'PointCloud2 field {name!r} has unsupported datatype {datatype}; '
                    f'PointField datatypes are 1..8 '
                    f'({", ".join(f"{v}={k}" for k, v in DATATYPE_NAMES.items())})')
            raise CloudError(text)
        if count > 1:
            text = (f'PointCloud2 field {name!r} has count={count}; only count <= 1 (one '
                    f'value per point) is supported, publish {count} separate fields instead')
            raise CloudError(text)
        specs.append((name, offset, datatype))

    if specs:
        extent = max(off + _DTYPES[dt].itemsize for _, off, dt in specs)
        if point_step == 0:
            text = (f'PointCloud2 point_step is 0; it must be the size of one point in bytes '
                    f'(>= {extent}, the extent of the fields)')
            raise CloudError(text)
        for name, off, dt in specs:
            size = _DTYPES[dt].itemsize
            if off + size > point_step:
                text = (f'PointCloud2 field {name!r} ({DATATYPE_NAMES[dt]}, {size} bytes at '
                        f'offset {off}) extends past point_step {point_step}; point_step '
                        f'must be >= {extent}, the extent of the fields')
                raise CloudError(text)
    if row_step != point_step * width:
        text = (f'PointCloud2 row_step {row_step} != point_step {point_step} * width {width} '
                f'= {point_step * width}; padded rows are not supported')
        raise CloudError(text)
    buf = _data_bytes(msg.data)
    if buf.shape[0] != row_step * height:
        text = (f'PointCloud2 data has {buf.shape[0]} bytes but row_step {row_step} * '
                f'height {height} = {row_step * height}')
        raise CloudError(text)
    names = [s[0] for s in specs]
    missing = [r for r in required if r not in names]
    if missing:
        text = f'PointCloud2 is missing required field(s) {missing}; it has fields {names}'
        raise CloudError(text)

    n = width * height
    out: dict[str, np.ndarray] = {}
    for name, off, dt in specs:
        src = _DTYPES[dt]
        target = np.dtype(np.float64) if src.kind == 'f' else src.newbyteorder('=')
        if n == 0:
            out[name] = np.zeros(0, dtype=target)
            continue
        column = np.ndarray(shape=(n,), dtype=src, buffer=buf, offset=off, strides=(point_step,))
        out[name] = column.astype(target)
    return out
