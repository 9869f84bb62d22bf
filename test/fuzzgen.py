"""Hypothesis strategies for the fuzz suite: the node's input messages and parameter values,
including the extreme finite values (1e160 quaternions, 3e38 float32, 1e300 float64) that the
simulator must bound where they enter it."""

from __future__ import annotations

import collections
from typing import Any

import numpy as np
from geometry_msgs.msg import Point, Pose, PoseStamped, Quaternion, Twist, Vector3
from hypothesis import strategies as st
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header

# Inputs generated / refused / survived, by kind: the README's reliability table.
COUNTS: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)

# Magnitudes that broke something once, or sit at a float format's edge.
EDGES = (0.0, 1e-300, 1e-9, 0.5, 1.0, 9.0, 1e3, 1e20, 1e25, 1.4e154, 1e160, 1e200,
         3.4e38, 1e300, 1.7976931348623157e308)


def big_floats(allow_nan: bool = True) -> st.SearchStrategy[float]:
    """Any float64, weighted towards the edges above (either sign), NaN and inf included."""
    edge = st.builds(lambda m, s: m * s, st.sampled_from(EDGES), st.sampled_from((1.0, -1.0)))
    return st.one_of(edge, st.floats(allow_nan=allow_nan, allow_infinity=allow_nan))


def quaternions() -> st.SearchStrategy[Quaternion]:
    return st.builds(Quaternion, x=big_floats(), y=big_floats(), z=big_floats(), w=big_floats())


def _vec() -> st.SearchStrategy[Vector3]:
    return st.builds(Vector3, x=big_floats(), y=big_floats(), z=big_floats())


def twists() -> st.SearchStrategy[Twist]:
    return st.builds(Twist, linear=_vec(), angular=_vec())


def points() -> st.SearchStrategy[Point]:
    return st.builds(Point, x=big_floats(), y=big_floats(), z=big_floats())


# Frame ids of pose commands: the world frame (the only one accepted), near misses, text that
# DDS carries oddly (it ends a string at a NUL) and a long one.
FRAMES = ('world', 'world', 'world', '', 'map', 'tank', 'World', ' world', 'world ', '/world',
          'world\x00', 'world\x00map', 'w\u00f6rld', 'x' * 10_000)


def _near() -> st.SearchStrategy[float]:
    """A coordinate near the tank's home [m]: the three within the fuzzed node's max_travel
    0.05 m most of the time."""
    return st.floats(-0.04, 0.04)


@st.composite
def pose_stampeds(draw: Any) -> PoseStamped:
    """tank/pose_cmd messages: a plausible command (world frame, near home, a finite
    quaternion of moderate size), the same with one part hostile (frame id from FRAMES or
    any text, coordinates from big_floats, any quaternion, zero included), or all hostile."""
    unit = st.floats(-1.0, 1.0)
    kind = draw(st.sampled_from(('plausible', 'frame', 'position', 'orientation', 'hostile')))
    bad_frame = st.one_of(st.sampled_from(FRAMES), st.text(max_size=12))
    bad_q = st.one_of(quaternions(), st.just(Quaternion(x=0.0, y=0.0, z=0.0, w=0.0)))
    frame = draw(bad_frame if kind in ('frame', 'hostile') else st.just('world'))
    coord = big_floats() if kind in ('position', 'hostile') else _near()
    position = Point(x=draw(coord), y=draw(coord), z=draw(coord))
    q = draw(bad_q if kind in ('orientation', 'hostile') else st.builds(
        Quaternion, x=unit, y=unit, z=unit, w=unit))
    return PoseStamped(header=Header(frame_id=frame), pose=Pose(position=position, orientation=q))


def pose_cmds(world: str = 'world') -> st.SearchStrategy[PoseStamped]:
    """tank/pose_cmd: half within 0.4 m of the origin (reachable under the default
    max_travel) with a generated attitude, half any floats; frames mostly `world`, sometimes
    another or empty."""
    near = st.floats(-0.23, 0.23)
    position = st.one_of(st.builds(Point, x=near, y=near, z=near), points())
    frame = st.sampled_from((world, world, world, 'tank', '', 'map'))
    return st.builds(PoseStamped, header=st.builds(Header, frame_id=frame),
                     pose=st.builds(Pose, position=position, orientation=quaternions()))


# PointField datatype -> numpy dtype (1..8); 0, 9 and 42 are invalid on purpose.
_NP = {1: 'i1', 2: 'u1', 3: 'i2', 4: 'u2', 5: 'i4', 6: 'u4', 7: 'f4', 8: 'f8'}
_NAMES = ('x', 'y', 'z', 'vx', 'vy', 'vz', 'rgb', 'intensity')


@st.composite
def clouds(draw: Any) -> PointCloud2:
    """A PointCloud2 that is sometimes valid, often not: fields (names, datatypes, counts,
    offsets), point_step, row_step, data length, endianness, height x width, values from
    tiny to 1e300 in float32 and float64."""
    valid_layout = draw(st.booleans())
    if valid_layout or draw(st.booleans()):
        names = ['x', 'y', 'z'] + (['vx', 'vy', 'vz'] if draw(st.booleans()) else [])
    else:
        names = draw(st.lists(st.sampled_from(_NAMES), max_size=7, unique=True))
    dtype_choice = st.sampled_from((7, 8)) if valid_layout else st.sampled_from(
        (7, 7, 8, 1, 2, 3, 4, 5, 6, 0, 9, 42))
    fields, off = [], 0
    for name in names:
        dt = draw(dtype_choice)
        size = np.dtype(_NP.get(dt, 'f4')).itemsize
        if not valid_layout and draw(st.integers(0, 5)) == 0:
            off = draw(st.integers(0, 48))
        count = 1 if valid_layout else draw(st.sampled_from((1, 1, 1, 0, 2)))
        fields.append(PointField(name=name, offset=off, datatype=dt, count=count))
        off += size
    point_step = off if valid_layout or draw(st.booleans()) else draw(st.integers(0, 64))
    n = draw(st.integers(0, 24))
    height = 1 if valid_layout or draw(st.booleans()) else draw(st.integers(0, 3))
    width = n
    scale = draw(st.sampled_from((0.3, 1.0, 1e20, 1e25, 3e38, 1e300)))
    finite = draw(st.booleans()) or valid_layout
    buf = np.zeros(max(point_step, 0) * width * height, np.uint8)
    big_endian = (not valid_layout) and draw(st.integers(0, 4)) == 0
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    for f in fields:
        dt = _NP.get(f.datatype)
        if dt is None or point_step <= 0:
            continue
        d = np.dtype(dt).newbyteorder('>' if big_endian else '<')
        if f.offset + d.itemsize > point_step:
            continue
        if f.name in ('x', 'y', 'z'):
            vals = rng.uniform(-0.6, 0.6, width * height) * (1.0 if valid_layout else scale)
        else:
            vals = rng.uniform(-1.0, 1.0, width * height) * scale
        if not finite and len(vals):
            vals[rng.integers(len(vals))] = rng.choice([np.nan, np.inf, -np.inf])
        if d.kind in 'iu':
            info = np.iinfo(d)
            vals = np.clip(np.nan_to_num(vals), info.min, info.max)
        with np.errstate(over='ignore', invalid='ignore'):
            col = vals.astype(d)
        view = buf.reshape(-1, point_step)[:, f.offset:f.offset + d.itemsize] if len(buf) else None
        if view is not None:
            view[:] = col.view(np.uint8).reshape(-1, d.itemsize)
    data = buf.tobytes()
    cut = 0 if valid_layout else draw(st.sampled_from((0, 0, 0, -1, 3, 4096)))
    if cut < 0:
        data = data[:cut]
    elif cut:
        data = data + b'\0' * cut
    row_step = point_step * width if valid_layout or draw(st.booleans()) else draw(
        st.integers(0, 2**31 - 1))
    msg = PointCloud2(header=Header(frame_id='tank'), height=height, width=width,
                      fields=fields, is_bigendian=big_endian, point_step=max(point_step, 0),
                      row_step=row_step, is_dense=finite)
    msg.data = data
    return msg


def param_values(kind: type) -> st.SearchStrategy[Any]:
    """Values of every ROS parameter type, biased to the spec's own kind and its edges."""
    ints = st.one_of(st.sampled_from((0, -1, 1, 2**31, 2**62, -(2**63), 2**63 - 1)),
                     st.integers(-(2**63), 2**63 - 1))
    anything = st.one_of(
        big_floats(), ints, st.booleans(), st.text(max_size=12),
        st.lists(big_floats(), max_size=4), st.lists(ints, max_size=4),
        st.lists(st.booleans(), max_size=3), st.lists(st.text(max_size=4), max_size=3))
    own = {float: big_floats(), int: ints, bool: st.booleans(), str: st.text(max_size=12),
           tuple: st.lists(big_floats(), min_size=3, max_size=3)}.get(kind, anything)
    return st.one_of(own, own, anything)
