"""visualization_msgs markers: the tank (wireframe and walls) and particles as SPHERE_LISTs."""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .errors import InputError
from .geometry import pose as make_pose
from .types import MessageTypes

__all__ = [
    'DIAMETER_DECIMALS', 'TankStyle', 'delete_all_marker', 'marker', 'sphere_lists',
    'tank_markers',
]

#: Diameters are grouped after rounding to this many decimals of a metre (1e-9 m).
DIAMETER_DECIMALS = 9

_IDENTITY_POSITION = (0.0, 0.0, 0.0)
_IDENTITY_XYZW = (0.0, 0.0, 0.0, 1.0)


def _rgba(types: MessageTypes, rgba: Sequence[float], what: str) -> Any:
    """Validate one colour of 4 floats in 0..1 and build a ColorRGBA."""
    c = np.asarray(rgba, dtype=np.float64)
    if c.shape != (4,) or not np.isfinite(c).all() or (c < 0.0).any() or (c > 1.0).any():
        msg = f'{what}: expected 4 floats r, g, b, a in 0..1, got {rgba!r}'
        raise InputError(msg)
    r, g, b, a = (float(v) for v in c.astype(np.float32))
    return types.ColorRGBA(r=r, g=g, b=b, a=a)


def marker(types: MessageTypes, header: Any, *, ns: str, marker_id: int, marker_type: int,
           pose: Any, scale: tuple[float, float, float], color: Any,
           points: list[Any] | None = None, colors: list[Any] | None = None) -> Any:
    """Build a Marker, every field by keyword (texture / mesh fields empty).

    Args:
        types: message classes of the backend.
        header: header; ``pose`` is in ``header.frame_id``.
        ns: namespace.
        marker_id: id within the namespace.
        marker_type: ``Marker.SPHERE_LIST`` etc.
        pose: ``geometry_msgs/Pose`` of the marker frame in the header frame; ``points``
            are in the marker frame [m].
        scale: x, y, z scale [m] (meaning depends on the type).
        color: ColorRGBA used when ``colors`` is empty.
        points: Points [m, marker frame].
        colors: per-point ColorRGBA (empty, or one per point).

    Returns:
        The marker, action ``ADD`` (delete_all_marker builds the DELETEALL one):
        ``lifetime`` 0 (forever), ``frame_locked`` False.
    """
    return _marker(types, header, ns, marker_id, marker_type, pose, scale, color,
                   (points, colors), types.Marker.ADD)


def _marker(types: MessageTypes, header: Any, ns: str, marker_id: int, marker_type: int,
            pose: Any, scale: tuple[float, float, float], color: Any,
            points_colors: tuple[list[Any] | None, list[Any] | None], action: int) -> Any:
    """marker() with the action (ADD, DELETE or DELETEALL) and (points, colors) as a pair."""
    points, colors = points_colors
    cls = types.Marker
    extra: dict[str, Any] = {}
    if types.CompressedImage is not None:  # Marker fields added in Iron
        empty_header = types.Header(stamp=types.Time(sec=0, nanosec=0), frame_id='')
        extra['texture_resource'] = ''
        extra['texture'] = types.construct(
            types.CompressedImage, arrays={'data': types.uint8_array(b'')},
            header=empty_header, format='')
        extra['uv_coordinates'] = []
        extra['mesh_file'] = types.construct(
            types.MeshFile, arrays={'data': types.uint8_array(b'')}, filename='')
    sx, sy, sz = (float(v) for v in scale)
    return cls(
        header=header,
        ns=str(ns),
        id=int(marker_id),
        type=int(marker_type),
        action=int(action),
        pose=pose,
        scale=types.Vector3(x=sx, y=sy, z=sz),
        color=color,
        lifetime=types.Duration(sec=0, nanosec=0),
        frame_locked=False,
        points=points if points is not None else [],
        colors=colors if colors is not None else [],
        text='',
        mesh_resource='',
        mesh_use_embedded_materials=False,
        **extra,
    )


def _indices(values: Any, n_vertices: int, what: str) -> np.ndarray:
    arr = np.asarray(values)
    if arr.size == 0:
        return np.zeros(0, dtype=np.intp)
    if arr.dtype.kind not in 'iu':
        msg = f'{what}: vertex indices must be integers, got dtype {arr.dtype}'
        raise InputError(msg)
    if arr.min() < 0 or arr.max() >= n_vertices:
        msg = f'{what}: vertex index out of range 0..{n_vertices - 1} ({arr.min()}..{arr.max()})'
        raise InputError(msg)
    return arr.astype(np.intp).reshape(-1)


@dataclass(frozen=True)
class TankStyle:
    """How tank_markers draws the tank: line_width [m] of the wireframe (``scale.x``),
    wall_rgba (translucent by default) and edge_rgba, r, g, b, a in 0..1."""

    line_width: float = 0.005
    wall_rgba: Sequence[float] = (0.6, 0.8, 1.0, 0.15)
    edge_rgba: Sequence[float] = (0.9, 0.9, 0.9, 1.0)


def tank_markers(types: MessageTypes, header: Any, vertices: ArrayLike, edges: ArrayLike,
                 faces: Sequence[Sequence[int]], position: ArrayLike,
                 orientation_xyzw: ArrayLike, *, ns: str = 'tank',
                 style: TankStyle = TankStyle()) -> Any:
    """Build the tank as a MarkerArray: LINE_LIST wireframe (id 0), TRIANGLE_LIST walls (id 1).

    Args:
        types: message classes of the backend.
        header: header; the tank pose is in ``header.frame_id``.
        vertices: (V, 3) corners [m, TANK frame].
        edges: (E, 2) vertex indices of the wireframe segments.
        faces: wall polygons, each a sequence of >= 3 vertex indices of a convex polygon
            (any winding); triangulated as a fan from its first vertex.
        position: (3,) tank origin [m, header frame].
        orientation_xyzw: (4,) tank orientation, quaternion x, y, z, w in the header frame
            (normalised here).
        ns: marker namespace.
        style: line width and colours (TankStyle).

    Returns:
        MarkerArray of the two markers, action ADD, pose = tank pose.

    Raises:
        InputError: bad shapes, non-finite values, out-of-range indices, a face with fewer
            than 3 vertices, a non-positive line width, a bad colour or a zero quaternion.
    """
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or not np.isfinite(v).all():
        msg = f'tank vertices: expected finite (V, 3) [m], got shape {v.shape}'
        raise InputError(msg)
    e = np.asarray(edges)
    if e.size and (e.ndim != 2 or e.shape[1] != 2):
        msg = f'tank edges: expected (E, 2) vertex indices, got shape {e.shape}'
        raise InputError(msg)
    edge_idx = _indices(e, v.shape[0], 'tank edges')
    fans: list[int] = []
    for k, face in enumerate(faces):
        f = _indices(list(face), v.shape[0], f'tank face {k}')
        if f.shape[0] < 3:
            msg = f'tank face {k}: a polygon needs >= 3 vertices, got {f.shape[0]}'
            raise InputError(msg)
        for i in range(1, f.shape[0] - 1):
            fans.extend((int(f[0]), int(f[i]), int(f[i + 1])))
    width = float(style.line_width)
    if not np.isfinite(width) or width <= 0.0:
        msg = f'tank line_width: expected a positive width [m], got {style.line_width!r}'
        raise InputError(msg)

    tank_pose = make_pose(types, position, orientation_xyzw, what='tank')
    edge_color = _rgba(types, style.edge_rgba, 'tank edge_rgba')
    wall_color = _rgba(types, style.wall_rgba, 'tank wall_rgba')
    xyz = ('x', 'y', 'z')
    wire = marker(
        types, header, ns=ns, marker_id=0, marker_type=types.Marker.LINE_LIST,
        pose=tank_pose, scale=(width, 0.0, 0.0), color=edge_color,
        points=types.bulk(types.Point, xyz, v[edge_idx]), colors=[])
    walls = marker(
        types, header, ns=ns, marker_id=1, marker_type=types.Marker.TRIANGLE_LIST,
        pose=make_pose(types, position, orientation_xyzw, what='tank'),
        scale=(1.0, 1.0, 1.0), color=wall_color,
        points=types.bulk(types.Point, xyz, v[np.asarray(fans, dtype=np.intp)]), colors=[])
    return types.MarkerArray(markers=[wire, walls])


def _colors01(rgba: ArrayLike, n: int) -> np.ndarray:
    """(N, 4) float32 colours in 0..1 from uint8 0..255 or floats 0..1; (4,) is broadcast."""
    c = np.asarray(rgba)
    if c.shape == (4,):
        c = np.broadcast_to(c, (n, 4))
    if c.shape != (n, 4):
        msg = f'sphere colours: expected rgba of shape ({n}, 4) or (4,), got {c.shape}'
        raise InputError(msg)
    if c.dtype == np.uint8:
        return c.astype(np.float32) / np.float32(255.0)
    c = c.astype(np.float32)
    if not np.isfinite(c).all() or (c < 0.0).any() or (c > 1.0).any():
        msg = 'sphere colours: float rgba must be finite and in 0..1 (or pass uint8 0..255)'
        raise InputError(msg)
    return c


def _color_objects(types: MessageTypes, colors01: np.ndarray) -> list[Any]:
    """One ColorRGBA per row, sharing one object between rows of equal colour when possible.

    Colours that are exactly k/255 in float32 (uint8 input, colormap output) are keyed by
    their 4 bytes; when at most half the rows are distinct only the distinct colours are
    built and the list repeats references to them (far fewer objects to create and collect).
    """
    n = colors01.shape[0]
    q = np.rint(colors01 * np.float32(255.0)).astype(np.uint8)
    if n and np.array_equal(q.astype(np.float32) / np.float32(255.0), colors01):
        key = np.ascontiguousarray(q).view(np.uint32).reshape(-1)
        _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
        if first.shape[0] <= n // 2:
            distinct = types.bulk(types.ColorRGBA, ('r', 'g', 'b', 'a'), colors01[first])
            return list(map(distinct.__getitem__, inverse.reshape(-1).tolist()))
    return types.bulk(types.ColorRGBA, ('r', 'g', 'b', 'a'), colors01)


def sphere_lists(types: MessageTypes, header: Any, pos: ArrayLike, diameters: ArrayLike,
                 rgba: ArrayLike, *, ns: str = 'particles') -> list[Any]:
    """Build SPHERE_LIST markers drawing every particle at its true diameter.

    A SPHERE_LIST has one scale for all its points, so particles are grouped by diameter
    (rounded to 1e-9 m): one marker per distinct diameter, ids 0, 1, 2... in ascending
    diameter, points in input order within a group. Point and colour lists are built with
    :meth:`MessageTypes.bulk` (the slow part for big N; see its notes). Points of equal
    colour share one ColorRGBA object (see ``_color_objects``): do not mutate
    ``marker.colors[i]`` in place, assign a new ColorRGBA instead.

    Args:
        types: message classes of the backend.
        header: header; positions are in ``header.frame_id`` (marker pose is identity).
        pos: (N, 3) particle centres [m].
        diameters: (N,) or scalar diameters [m], > 0.
        rgba: (N, 4) or (4,) colours: floats in 0..1 or uint8 0..255.
        ns: marker namespace.

    Returns:
        The markers (empty list for N == 0; publish :func:`delete_all_marker` to clear).

    Raises:
        InputError: bad shapes, non-finite positions, non-positive diameters, bad colours.
    """
    p = np.asarray(pos, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        msg = f'sphere positions: expected shape (N, 3) [m], got {p.shape}'
        raise InputError(msg)
    n = p.shape[0]
    if not np.isfinite(p).all():
        msg = f'sphere positions: {int((~np.isfinite(p)).any(axis=1).sum())} of {n} are NaN/inf'
        raise InputError(msg)
    d = np.asarray(diameters, dtype=np.float64)
    if d.ndim == 0:
        d = np.full(n, float(d))
    if d.shape != (n,):
        msg = f'sphere diameters: expected shape ({n},) or a scalar [m], got {d.shape}'
        raise InputError(msg)
    if n and (not np.isfinite(d).all() or d.min() <= 0.0):
        msg = 'sphere diameters: must be finite and > 0 [m]'
        raise InputError(msg)
    colors01 = _colors01(rgba, n)
    if n == 0:
        return []

    groups, inverse = np.unique(np.round(d, DIAMETER_DECIMALS), return_inverse=True)
    inverse = inverse.reshape(-1)
    order = np.argsort(inverse, kind='stable')
    stops = np.cumsum(np.bincount(inverse, minlength=groups.shape[0]))
    points = types.bulk(types.Point, ('x', 'y', 'z'), p[order])
    colors = _color_objects(types, colors01[order])
    out = []
    start = 0
    for k, (diameter, stop) in enumerate(zip(groups.tolist(), stops.tolist(), strict=True)):
        out.append(marker(
            types, header, ns=ns, marker_id=k, marker_type=types.Marker.SPHERE_LIST,
            pose=make_pose(types, _IDENTITY_POSITION, _IDENTITY_XYZW),
            scale=(diameter, diameter, diameter),
            color=types.ColorRGBA(r=1.0, g=1.0, b=1.0, a=1.0),
            points=points[start:stop], colors=colors[start:stop]))
        start = stop
    return out


def delete_all_marker(types: MessageTypes, header: Any, ns: str = '') -> Any:
    """Build a DELETEALL marker (clears every marker of ``ns``; all namespaces if empty).

    Args:
        types: message classes of the backend.
        header: header (RViz ignores its frame for DELETEALL).
        ns: namespace to clear.

    Returns:
        The marker.
    """
    return _marker(types, header, ns, 0, types.Marker.SPHERE_LIST,
                   make_pose(types, _IDENTITY_POSITION, _IDENTITY_XYZW), (1.0, 1.0, 1.0),
                   types.ColorRGBA(r=1.0, g=1.0, b=1.0, a=1.0), (None, None),
                   types.Marker.DELETEALL)
