"""Tests of msg_adapters: clouds, markers, geometry and stamps for rclpy and rosbags alike."""
from __future__ import annotations

import os

# Before anything can import rclpy: keep any DDS traffic on this machine and domain.
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ['ROS_DOMAIN_ID'] = '87'

import array  # noqa: E402
import math  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from types import SimpleNamespace  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

import msg_adapters as ma  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
BACKENDS = ('rclpy', 'rosbags')


def _types(backend: str) -> ma.MessageTypes:
    return ma.rclpy_types() if backend == 'rclpy' else ma.rosbags_types()


def _cdr(types: ma.MessageTypes, msg: object) -> bytes:
    if types.backend == 'rclpy':
        return serialize_message(msg)
    return bytes(types.typestore.serialize_cdr(msg, types.typename(msg)))


def _columns(n: int = 7) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(3)
    return {
        'x': rng.normal(size=n).astype(np.float32),
        'y': rng.normal(size=n).astype(np.float32),
        'z': rng.normal(size=n).astype(np.float32),
        'rgb': ma.pack_rgb(rng.integers(0, 256, size=(n, 3), dtype=np.uint8)),
        'speed': rng.random(n).astype(np.float32),
        'id': np.arange(n, dtype=np.uint32) + 4_000_000_000,
        'flag': (np.arange(n) % 2).astype(np.uint8),
        'level': np.arange(n, dtype=np.int16) - 3,
        'energy': rng.normal(size=n),  # float64
        'tick': np.arange(n, dtype=np.int8) - 100,
        'count': np.arange(n, dtype=np.uint16) * 1000,
        'delta': np.arange(n, dtype=np.int32) + np.int32(-2**31 + 5),
    }


# Layout documented in msg_adapters.pointcloud: offsets aligned to min(size, 4), step to 4.
EXPECTED_LAYOUT = [
    ('x', 0, 7), ('y', 4, 7), ('z', 8, 7), ('rgb', 12, 7), ('speed', 16, 7), ('id', 20, 6),
    ('flag', 24, 2), ('level', 26, 3), ('energy', 28, 8), ('tick', 36, 1), ('count', 38, 4),
    ('delta', 40, 5),
]
EXPECTED_POINT_STEP = 44


def _pose_args() -> tuple[np.ndarray, np.ndarray]:
    return np.array([0.1, -0.2, 0.3]), np.array([0.0, 0.0, math.sin(0.3), math.cos(0.3)])


def _cube() -> tuple[np.ndarray, np.ndarray, list[list[int]]]:
    v = np.array([[x, y, z] for x in (0.0, 0.4) for y in (0.0, 0.3) for z in (0.0, 0.5)])
    edges = np.array([[a, b] for a in range(8) for b in range(a + 1, 8)
                      if bin(a ^ b).count('1') == 1])
    faces = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
    return v, edges, faces


# -- import ------------------------------------------------------------------------------------

def test_import_does_not_load_rclpy_or_rosbags() -> None:
    """Importing msg_adapters loads neither rclpy, rosbags nor any message package."""
    code = ('import sys, msg_adapters; '
            'bad = [m for m in sys.modules if m.split(".")[0] in '
            '("rclpy", "rosbags", "sensor_msgs", "visualization_msgs", "geometry_msgs")]; '
            'print(bad); sys.exit(1 if bad else 0)')
    result = subprocess.run([sys.executable, '-c', code], cwd=REPO, capture_output=True,
                            text=True, check=False, timeout=60)
    assert result.returncode == 0, result.stdout + result.stderr


# -- clouds ------------------------------------------------------------------------------------

@pytest.mark.parametrize('backend', BACKENDS)
def test_cloud_round_trip_and_layout(backend: str) -> None:
    """Arrays -> cloud -> arrays is lossless and the layout is exactly as documented."""
    types = _types(backend)
    cols = _columns()
    msg = ma.cloud_from_arrays(types, ma.header(types, 'world', 5), cols)
    assert [(f.name, f.offset, f.datatype, f.count) for f in msg.fields] == [
        (name, off, dt, 1) for name, off, dt in EXPECTED_LAYOUT]
    assert msg.point_step == EXPECTED_POINT_STEP
    assert msg.row_step == EXPECTED_POINT_STEP * 7
    assert (msg.height, msg.width) == (1, 7)
    assert msg.is_bigendian is False
    assert msg.is_dense is True
    assert len(msg.data) == EXPECTED_POINT_STEP * 7
    if backend == 'rclpy':
        assert isinstance(msg.data, array.array)
        assert msg.data.typecode == 'B'
    else:
        assert isinstance(msg.data, np.ndarray)
        assert msg.data.dtype == np.uint8
    back = ma.cloud_to_arrays(msg)
    assert list(back) == list(cols)
    for name, values in cols.items():
        got = back[name]
        if values.dtype.kind == 'f':
            assert got.dtype == np.float64
            np.testing.assert_array_equal(got, values.astype(np.float64))
        else:
            assert got.dtype == values.dtype
            np.testing.assert_array_equal(got, values)
    np.testing.assert_array_equal(ma.unpack_rgb(back['rgb']), ma.unpack_rgb(cols['rgb']))


@pytest.mark.parametrize('backend', BACKENDS)
def test_cloud_is_dense_false_with_nan(backend: str) -> None:
    """A NaN in a float column clears is_dense; the packed rgb field is not checked."""
    types = _types(backend)
    hdr = ma.header(types, 'world', 0)
    x = np.array([0.0, np.nan, 1.0], dtype=np.float32)
    assert ma.cloud_from_arrays(types, hdr, {'x': x}).is_dense is False
    rgb = np.array([0xFFFFFFFF, 0, 0], dtype=np.uint32).view(np.float32)  # NaN bit pattern
    msg = ma.cloud_from_arrays(types, hdr, {'x': np.zeros(3, np.float32), 'rgb': rgb})
    assert msg.is_dense is True


@pytest.mark.parametrize('backend', BACKENDS)
def test_cloud_padding_bytes_are_zero(backend: str) -> None:
    """Points are written into the data container in place: alignment padding is 0, not
    whatever the memory held, and the bytes are the structured points' bytes."""
    types = _types(backend)
    for _ in range(3):  # fresh containers may reuse freed memory
        cols = {'a': np.array([1, 2, 3], np.uint8), 'b': np.array([0.5, -1.0, 2.0], np.float32)}
        msg = ma.cloud_from_arrays(types, ma.header(types, 'world', 0), cols)
        assert msg.point_step == 8 and [f.offset for f in msg.fields] == [0, 4]
        raw = np.frombuffer(bytes(msg.data), np.uint8).reshape(3, 8)
        np.testing.assert_array_equal(raw[:, 1:4], 0)
        np.testing.assert_array_equal(raw[:, 0], [1, 2, 3])
        np.testing.assert_array_equal(raw[:, 4:].copy().view(np.float32)[:, 0], cols['b'])
        del msg


@pytest.mark.parametrize('backend', BACKENDS)
def test_particle_cloud_fields(backend: str) -> None:
    """particle_cloud writes x, y, z, rgb, speed then extras, and reads back."""
    types = _types(backend)
    n = 5
    pos = np.linspace(0.0, 1.0, 3 * n).reshape(n, 3)
    rgb = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255], [1, 2, 3], [250, 128, 7]], np.uint8)
    speed = np.arange(n, dtype=np.float64) * 0.5
    extra = {'vx': np.ones(n, np.float32), 'id': np.arange(n, dtype=np.uint32),
             'radius': np.full(n, 0.01, np.float32)}
    msg = ma.particle_cloud(types, ma.header(types, 'tank', 1), pos, rgb=rgb, speed=speed,
                            extra=extra)
    assert [(f.name, f.offset, f.datatype) for f in msg.fields] == [
        ('x', 0, 7), ('y', 4, 7), ('z', 8, 7), ('rgb', 12, 7), ('speed', 16, 7),
        ('vx', 20, 7), ('id', 24, 6), ('radius', 28, 7)]
    assert msg.point_step == 32
    back = ma.cloud_to_arrays(msg)
    np.testing.assert_allclose(np.stack([back['x'], back['y'], back['z']], axis=1), pos,
                               rtol=1e-6)
    np.testing.assert_array_equal(ma.unpack_rgb(back['rgb']), rgb)
    np.testing.assert_array_equal(back['speed'], speed)
    np.testing.assert_array_equal(back['id'], np.arange(n))
    with pytest.raises(ma.CloudError, match='clashes with a standard particle field'):
        ma.particle_cloud(types, msg.header, pos, extra={'speed': speed})
    with pytest.raises(ma.CloudError, match=r'expected shape \(N, 3\)'):
        ma.particle_cloud(types, msg.header, pos[:, :2])


@pytest.mark.parametrize('backend', BACKENDS)
def test_empty_cloud(backend: str) -> None:
    """A zero-point cloud round-trips to empty arrays of the right dtypes."""
    types = _types(backend)
    msg = ma.particle_cloud(types, ma.header(types, 'world', 0), np.zeros((0, 3)),
                            speed=np.zeros(0))
    assert (msg.width, msg.height, msg.row_step, len(msg.data)) == (0, 1, 0, 0)
    back = ma.cloud_to_arrays(msg)
    assert list(back) == ['x', 'y', 'z', 'speed']
    assert all(v.shape == (0,) and v.dtype == np.float64 for v in back.values())


def test_cloud_from_arrays_rejects_bad_columns() -> None:
    """Unsupported dtypes, unequal lengths, 2-D columns and no columns raise CloudError."""
    types = ma.rosbags_types()
    hdr = ma.header(types, 'world', 0)
    with pytest.raises(ma.CloudError, match='dtype int64 has no PointField datatype'):
        ma.cloud_from_arrays(types, hdr, {'x': np.zeros(3, np.int64)})
    with pytest.raises(ma.CloudError, match=r'dtype bool .*uint8'):
        ma.cloud_from_arrays(types, hdr, {'x': np.zeros(3, bool)})
    with pytest.raises(ma.CloudError, match="column 'y' has 2 values but column 'x' has 3"):
        ma.cloud_from_arrays(types, hdr, {'x': np.zeros(3, np.float32),
                                          'y': np.zeros(2, np.float32)})
    with pytest.raises(ma.CloudError, match=r'expected shape \(N,\)'):
        ma.cloud_from_arrays(types, hdr, {'x': np.zeros((3, 1), np.float32)})
    with pytest.raises(ma.CloudError, match='at least one column'):
        ma.cloud_from_arrays(types, hdr, {})


def _set_field(msg: object, index: int, **changes: int) -> None:
    field = msg.fields[index]
    for key, value in changes.items():
        setattr(field, key, value)


def _shorten_data(types: ma.MessageTypes, msg: object) -> None:
    raw = bytes(msg.data)[:-1]
    msg.data = types.uint8_array(raw)


MALFORMED = {
    'missing required': (lambda t, m: None, ('x', 'y', 'z', 'intensity'),
                         r"missing required field\(s\) \['intensity'\]; it has fields"),
    'unsupported datatype': (lambda t, m: _set_field(m, 1, datatype=9), ('x',),
                             "field 'y' has unsupported datatype 9; PointField datatypes "
                             'are 1..8'),
    'datatype zero': (lambda t, m: _set_field(m, 0, datatype=0), ('x',),
                      'unsupported datatype 0'),
    'count > 1': (lambda t, m: _set_field(m, 0, count=3), ('x',),
                  r"field 'x' has count=3; only count <= 1 .* is supported"),
    'big endian': (lambda t, m: setattr(m, 'is_bigendian', True), ('x',),
                   'is_bigendian=True is not supported'),
    'point_step zero': (lambda t, m: setattr(m, 'point_step', 0), ('x',),
                        'point_step is 0; it must be the size of one point'),
    'point_step too small': (lambda t, m: setattr(m, 'point_step', 10), ('x',),
                             r"field 'z' \(FLOAT32, 4 bytes at offset 8\) extends past "
                             'point_step 10; point_step must be >= 16'),
    'field past point_step': (lambda t, m: _set_field(m, 3, offset=14), ('x',),
                              r"field 'speed' \(FLOAT32, 4 bytes at offset 14\) extends "
                              'past point_step 16'),
    'row_step mismatch': (lambda t, m: setattr(m, 'row_step', m.row_step + 4), ('x',),
                          r'row_step 68 != point_step 16 \* width 4 = 64'),
    'data too short': (_shorten_data, ('x',),
                       r'data has 63 bytes but row_step 64 \* height 1 = 64'),
    'height mismatch': (lambda t, m: setattr(m, 'height', 2), ('x',),
                        r'data has 64 bytes but row_step 64 \* height 2 = 128'),
    'duplicate field': (lambda t, m: setattr(m.fields[1], 'name', 'x'), ('x',),
                        "field 'x' appears twice"),
}


@pytest.mark.parametrize('backend', BACKENDS)
@pytest.mark.parametrize('case', sorted(MALFORMED))
def test_malformed_cloud_raises(backend: str, case: str) -> None:
    """Every malformed cloud raises CloudError with an actionable message."""
    types = _types(backend)
    msg = ma.particle_cloud(types, ma.header(types, 'world', 0),
                            np.zeros((4, 3)), speed=np.zeros(4))
    ma.cloud_to_arrays(msg)  # valid before the change
    mutate, required, pattern = MALFORMED[case]
    mutate(types, msg)
    with pytest.raises(ma.CloudError, match=pattern):
        ma.cloud_to_arrays(msg, required=required)


def test_cloud_to_arrays_accepts_bytes_and_lists() -> None:
    """Data given as bytes or as a list of ints decodes like array('B')."""
    types = ma.rclpy_types()
    msg = ma.cloud_from_arrays(types, ma.header(types, 'w', 0), _columns(4))
    expected = ma.cloud_to_arrays(msg)
    for data in (bytes(msg.data), list(msg.data), bytearray(msg.data)):
        fake = SimpleNamespace(**{k: getattr(msg, k) for k in (
            'height', 'width', 'fields', 'is_bigendian', 'point_step', 'row_step')}, data=data)
        got = ma.cloud_to_arrays(fake)
        for name, values in expected.items():
            np.testing.assert_array_equal(got[name], values)
    bad = SimpleNamespace(**vars(fake))
    bad.data = [0, 1, 300] + [0] * (len(msg.data) - 3)
    with pytest.raises(ma.CloudError, match=r'expected bytes or 0..255 integers'):
        ma.cloud_to_arrays(bad)


# -- identical CDR across backends ---------------------------------------------------------------

def _same_cloud(types: ma.MessageTypes) -> object:
    return ma.particle_cloud(
        types, ma.header(types, 'world', 1_700_000_000_123_456_789),
        np.arange(30, dtype=np.float64).reshape(10, 3) * 0.01,
        rgb=ma.colormap(np.arange(10), 0, 9),
        speed=np.linspace(0, 2, 10),
        extra={'id': np.arange(10, dtype=np.uint32), 'flag': np.ones(10, np.uint8)})


def _same_markers(types: ma.MessageTypes) -> object:
    hdr = ma.header(types, 'world', 42)
    v, e, f = _cube()
    arr = ma.tank_markers(types, hdr, v, e, f, *_pose_args())
    pos = np.arange(12, dtype=np.float64).reshape(4, 3) * 0.1
    spheres = ma.sphere_lists(types, hdr, pos, [0.02, 0.01, 0.02, 0.03],
                              np.array([[255, 0, 0, 255], [0, 255, 0, 128],
                                        [0, 0, 255, 255], [9, 9, 9, 9]], np.uint8))
    arr.markers.extend(spheres)
    many = np.arange(60, dtype=np.float64).reshape(20, 3) * 0.01
    two_colours = np.concatenate([ma.colormap(many[:, 0] > 0.3, 0, 1),
                                  np.full((20, 1), 200, np.uint8)], axis=1)
    arr.markers.extend(ma.sphere_lists(types, hdr, many, 0.015, two_colours, ns='repeated'))
    arr.markers.append(ma.delete_all_marker(types, hdr, 'particles'))
    return arr


def _same_pose(types: ma.MessageTypes) -> object:
    return ma.pose_stamped(types, ma.header(types, 'world', 7), *_pose_args())


@pytest.mark.parametrize('build', [_same_cloud, _same_markers, _same_pose],
                         ids=['PointCloud2', 'MarkerArray', 'PoseStamped'])
def test_rclpy_and_rosbags_serialise_identically(build: object) -> None:
    """The same adapter call gives identical CDR with rclpy and with rosbags.

    rclpy's serialize_message (rmw_serialize, Fast CDR) leaves the CDR alignment padding
    uninitialised (heap garbage; rosbags writes zeros), so bytes are compared exactly except
    at padding, and again exactly after rosbags re-encodes rclpy's bytes.
    """
    r, b = ma.rclpy_types(), ma.rosbags_types()
    msg_r, msg_b = build(r), build(b)
    name = r.typename(msg_r)
    assert name == b.typename(msg_b)
    cdr_r = serialize_message(msg_r)
    cdr_b = bytes(b.typestore.serialize_cdr(msg_b, name))
    assert len(cdr_r) == len(cdr_b) > 8
    differ = [i for i in range(len(cdr_b)) if cdr_r[i] != cdr_b[i]]
    assert all(cdr_b[i] == 0 for i in differ), 'rclpy and rosbags differ outside padding'
    reencoded = bytes(b.typestore.serialize_cdr(b.typestore.deserialize_cdr(cdr_r, name), name))
    assert reencoded == cdr_b
    assert deserialize_message(cdr_b, type(msg_r)) == msg_r
    assert b.serialize(msg_b) == cdr_b


def test_rosbags_cloud_deserialised_by_rclpy_reads_back() -> None:
    """A rosbags cloud deserialised by rclpy decodes to the same arrays."""
    r, b = ma.rclpy_types(), ma.rosbags_types()
    msg_b = _same_cloud(b)
    cdr = bytes(b.typestore.serialize_cdr(msg_b, 'sensor_msgs/msg/PointCloud2'))
    msg_r = deserialize_message(cdr, r.PointCloud2)
    assert msg_r.header.frame_id == 'world'
    assert ma.ns_from_time(msg_r.header.stamp) == 1_700_000_000_123_456_789
    got, want = ma.cloud_to_arrays(msg_r), ma.cloud_to_arrays(msg_b)
    assert list(got) == list(want)
    for name in want:
        np.testing.assert_array_equal(got[name], want[name])
    # and the other way round, through MessageTypes.deserialize
    again = b.deserialize(r.serialize(msg_r), b.PointCloud2)
    np.testing.assert_array_equal(ma.cloud_to_arrays(again)['speed'], want['speed'])


def test_rclpy_messages_pass_field_checks() -> None:
    """With ROS_PYTHON_CHECK_FIELDS=1 every rclpy adapter output passes rosidl's checks."""
    code = '\n'.join([
        'import numpy as np, msg_adapters as ma',
        't = ma.rclpy_types()',
        'h = ma.header(t, "w", 3)',
        'pos = np.random.default_rng(0).random((50, 3))',
        'c = ma.particle_cloud(t, h, pos, rgb=ma.colormap(pos[:, 0], 0, 1), speed=pos[:, 1])',
        'assert c.data.typecode == "B"',
        'v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)',
        'ma.tank_markers(t, h, v, [[0, 1], [1, 2]], [[0, 1, 2]], [0, 0, 0], [0, 0, 0, 2])',
        'm = ma.sphere_lists(t, h, pos, np.where(pos[:, 2] > .5, .01, .02), [1, 0, 0, 1])',
        'assert m[0].points[0]._check_fields is True',
        'm[0].points[0].x = 1.0',
        'ma.delete_all_marker(t, h)',
        'ma.pose_stamped(t, h, [0, 0, 0], [0, 0, 0, 1])',
        'ma.time_from_sec(t, 1.5)',
    ])
    env = dict(os.environ, ROS_PYTHON_CHECK_FIELDS='1')
    result = subprocess.run([sys.executable, '-c', code], cwd=REPO, env=env,
                            capture_output=True, text=True, check=False, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr


# -- colour ------------------------------------------------------------------------------------

def test_pack_unpack_rgb_round_trip() -> None:
    """pack_rgb/unpack_rgb round-trip, also through float64, with RViz/Foxglove bit order."""
    rgb = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255], [18, 52, 86], [255, 255, 255]],
                   np.uint8)
    packed = ma.pack_rgb(rgb)
    assert packed.dtype == np.float32
    np.testing.assert_array_equal(ma.unpack_rgb(packed), rgb)
    np.testing.assert_array_equal(ma.unpack_rgb(packed.astype(np.float64)), rgb)
    as_uint = ma.pack_rgb(rgb, as_float=False)
    assert as_uint.dtype == np.uint32
    assert int(as_uint[3]) == 0x00123456  # 0x00RRGGBB, as both viewers decode it
    assert bytes(packed[3:4].tobytes()) == bytes([0x56, 0x34, 0x12, 0x00])  # B, G, R, 0 in memory
    np.testing.assert_array_equal(ma.unpack_rgb(as_uint), rgb)
    np.testing.assert_array_equal(ma.unpack_rgb(as_uint.astype(np.int32)), rgb)
    with pytest.raises(ma.CloudError, match=r'expected uint8 0..255'):
        ma.pack_rgb(rgb / 255.0)
    with pytest.raises(ma.CloudError, match=r'values must be in 0..255'):
        ma.pack_rgb(np.array([[256, 0, 0]]))


def test_every_packed_colour_is_a_finite_float() -> None:
    """All 2**24 packed colours are finite float32 values and survive float64 exactly."""
    bits = np.arange(2**24, dtype=np.uint32)
    as_float = bits.view(np.float32)
    assert np.isfinite(as_float).all()
    np.testing.assert_array_equal(as_float.astype(np.float64).astype(np.float32).view(np.uint32),
                                  bits)


def test_colormap() -> None:
    """The colormap returns (N, 3) uint8, clips, and maps NaN to the low colour."""
    out = ma.colormap(np.array([-1.0, 0.0, 0.5, 1.0, 2.0, np.nan]), 0.0, 1.0)
    assert out.shape == (6, 3)
    assert out.dtype == np.uint8
    np.testing.assert_array_equal(out[0], [0x44, 0x01, 0x54])
    np.testing.assert_array_equal(out[1], out[0])
    np.testing.assert_array_equal(out[2], [0x21, 0x90, 0x8C])
    np.testing.assert_array_equal(out[3], [0xFD, 0xE7, 0x25])
    np.testing.assert_array_equal(out[4], out[3])
    np.testing.assert_array_equal(out[5], out[0])
    blues = ma.colormap([0.0, 1.0], 0, 1, name='blues')
    np.testing.assert_array_equal(blues, [[0xF7, 0xFB, 0xFF], [0x08, 0x30, 0x6B]])
    np.testing.assert_array_equal(ma.colormap([5.0, 7.0], 3.0, 3.0), [[0x44, 0x01, 0x54]] * 2)
    with pytest.raises(ma.InputError, match='unknown map'):
        ma.colormap([0.0], 0, 1, name='jet')  # type: ignore[arg-type]
    with pytest.raises(ma.InputError, match='lo <= hi'):
        ma.colormap([0.0], 1, 0)
    table = ma.colormap_table('viridis')
    assert table.shape == (ma.COLORMAP_LEVELS + 1, 3) and not table.flags.writeable
    np.testing.assert_array_equal(ma.colormap([0.25], 0, 1), table[[ma.COLORMAP_LEVELS // 4]])
    with pytest.raises(ma.InputError, match='unknown map'):
        ma.colormap_table('jet')  # type: ignore[arg-type]


# -- markers -----------------------------------------------------------------------------------

@pytest.mark.parametrize('backend', BACKENDS)
def test_sphere_lists_group_by_diameter(backend: str) -> None:
    """Mixed diameters give one SPHERE_LIST per diameter, ascending ids, per-point colours."""
    types = _types(backend)
    hdr = ma.header(types, 'world', 9)
    pos = np.arange(18, dtype=np.float64).reshape(6, 3)
    diam = np.array([0.02, 0.01, 0.02, 0.01 + 1e-12, 0.03, 0.01])
    rgba = np.array([[255, 0, 0, 255], [0, 255, 0, 255], [0, 0, 255, 255],
                     [51, 102, 153, 204], [1, 1, 1, 1], [0, 0, 0, 0]], np.uint8)
    markers = ma.sphere_lists(types, hdr, pos, diam, rgba, ns='balls')
    assert [m.id for m in markers] == [0, 1, 2]
    assert [m.scale.x for m in markers] == [0.01, 0.02, 0.03]
    assert all(m.scale.x == m.scale.y == m.scale.z for m in markers)
    assert all(m.type == types.Marker.SPHERE_LIST and m.action == types.Marker.ADD
               for m in markers)
    assert all(m.ns == 'balls' and m.header.frame_id == 'world' for m in markers)
    groups = [[1, 3, 5], [0, 2], [4]]
    for m, idx in zip(markers, groups, strict=True):
        assert [(p.x, p.y, p.z) for p in m.points] == [tuple(pos[i]) for i in idx]
        assert len(m.colors) == len(idx)
        for c, i in zip(m.colors, idx, strict=True):
            np.testing.assert_allclose([c.r, c.g, c.b, c.a], rgba[i] / 255.0, rtol=1e-6)
        assert m.frame_locked is False
        assert (m.lifetime.sec, m.lifetime.nanosec) == (0, 0)
        assert (m.pose.orientation.w, m.pose.position.x) == (1.0, 0.0)
    single = ma.sphere_lists(types, hdr, pos, 0.05, (0.1, 0.2, 0.3, 1.0))
    assert len(single) == 1
    assert len(single[0].points) == 6
    assert ma.sphere_lists(types, hdr, np.zeros((0, 3)), np.zeros(0), np.zeros((0, 4))) == []
    with pytest.raises(ma.InputError, match='must be finite and > 0'):
        ma.sphere_lists(types, hdr, pos, np.zeros(6), rgba)
    with pytest.raises(ma.InputError, match='1 of 6 are NaN/inf'):
        ma.sphere_lists(types, hdr, np.where(pos == 4.0, np.nan, pos), diam, rgba)
    with pytest.raises(ma.InputError, match=r'float rgba must be finite and in 0..1'):
        ma.sphere_lists(types, hdr, pos, diam, rgba.astype(float))


@pytest.mark.parametrize('backend', BACKENDS)
def test_sphere_colours_shared_when_repeated(backend: str) -> None:
    """Repeated uint8/colormap colours reuse ColorRGBA objects and keep exact values."""
    types = _types(backend)
    n = 40
    pos = np.arange(3 * n, dtype=np.float64).reshape(n, 3)
    palette = np.array([[255, 0, 0, 255], [0, 128, 255, 64]], np.uint8)
    rgba = palette[np.arange(n) % 2]
    diam = np.where(np.arange(n) < 10, 0.01, 0.02)
    markers = ma.sphere_lists(types, ma.header(types, 'world', 0), pos, diam, rgba)
    colours = [c for m in markers for c in m.colors]
    assert len({id(c) for c in colours}) == 2
    got = np.array([[c.r, c.g, c.b, c.a] for c in colours])
    order = np.argsort(np.round(diam, 9), kind='stable')
    np.testing.assert_array_equal(got, (rgba[order].astype(np.float32) / np.float32(255.0)))
    distinct = np.random.default_rng(2).random((n, 4))
    markers = ma.sphere_lists(types, markers[0].header, pos, diam, distinct)
    assert len({id(c) for m in markers for c in m.colors}) == n


@pytest.mark.parametrize('backend', BACKENDS)
def test_tank_markers(backend: str) -> None:
    """The tank is a LINE_LIST wireframe (id 0) and fan-triangulated walls (id 1) at its pose."""
    types = _types(backend)
    v, e, f = _cube()
    position, q = _pose_args()
    arr = ma.tank_markers(types, ma.header(types, 'world', 1), v, e, f,
                          position, 3.0 * q, style=ma.TankStyle(line_width=0.01))
    wire, walls = arr.markers
    assert (wire.id, wire.type, walls.id, walls.type) == (
        0, types.Marker.LINE_LIST, 1, types.Marker.TRIANGLE_LIST)
    assert len(wire.points) == 2 * 12
    assert len(walls.points) == 3 * 2 * 6
    assert wire.scale.x == 0.01
    assert (walls.scale.x, walls.scale.y, walls.scale.z) == (1.0, 1.0, 1.0)
    first = walls.points[:3]
    assert [(p.x, p.y, p.z) for p in first] == [tuple(v[0]), tuple(v[1]), tuple(v[3])]
    for m in (wire, walls):
        assert m.ns == 'tank'
        assert m.action == types.Marker.ADD
        assert m.frame_locked is False
        assert (m.pose.position.x, m.pose.position.y, m.pose.position.z) == tuple(position)
        o = m.pose.orientation
        np.testing.assert_allclose([o.x, o.y, o.z, o.w], q)  # normalised
    np.testing.assert_allclose([walls.color.r, walls.color.a], [0.6, 0.15], rtol=1e-6)
    assert (wire.color.r, wire.color.a) == (pytest.approx(0.9), 1.0)
    with pytest.raises(ma.InputError, match='tank/orientation: quaternion has zero norm'):
        ma.tank_markers(types, wire.header, v, e, f, position, np.zeros(4))
    with pytest.raises(ma.InputError, match=r'tank face 0: a polygon needs >= 3 vertices'):
        ma.tank_markers(types, wire.header, v, e, [[0, 1]], position, q)
    with pytest.raises(ma.InputError, match=r'tank edges: vertex index out of range 0..7'):
        ma.tank_markers(types, wire.header, v, [[0, 8]], f, position, q)


@pytest.mark.parametrize('backend', BACKENDS)
def test_delete_all_marker(backend: str) -> None:
    """delete_all_marker has action DELETEALL and the namespace."""
    types = _types(backend)
    m = ma.delete_all_marker(types, ma.header(types, 'world', 0), 'particles')
    assert m.action == types.Marker.DELETEALL == 3
    assert m.ns == 'particles'


@pytest.mark.parametrize('backend', BACKENDS)
def test_bulk_matches_keyword_construction(backend: str) -> None:
    """MessageTypes.bulk builds the same messages as keyword construction."""
    types = _types(backend)
    values = np.random.default_rng(1).random((20, 3))
    fast = types.bulk(types.Point, ('x', 'y', 'z'), values)
    slow = [types.Point(x=a, y=b, z=c) for a, b, c in values.tolist()]
    assert fast == slow
    with pytest.raises(ma.AdapterError, match=r'values must have shape \(N, 3\)'):
        types.bulk(types.Point, ('x', 'y', 'z'), values[:, :2])


# -- geometry ----------------------------------------------------------------------------------

@pytest.mark.parametrize('backend', BACKENDS)
def test_quaternion_validation(backend: str) -> None:
    """NaN, inf and zero quaternions are rejected; non-unit ones are normalised and flagged."""
    types = _types(backend)
    q_msg = types.Quaternion(x=0.0, y=0.0, z=0.0, w=2.0)
    q, normalised = ma.quaternion_from_msg(q_msg, 'tank/orientation')
    np.testing.assert_array_equal(q, [0.0, 0.0, 0.0, 1.0])
    assert normalised is True
    q, normalised = ma.quaternion_from_msg(types.Quaternion(x=0.0, y=0.6, z=0.0, w=0.8))
    assert normalised is False
    assert q.dtype == np.float64
    zero = types.Quaternion(x=0.0, y=0.0, z=0.0, w=0.0)
    with pytest.raises(ma.InputError) as info:
        ma.quaternion_from_msg(zero, 'tank/orientation')
    assert str(info.value) == 'tank/orientation: quaternion has zero norm; ignored'
    with pytest.raises(ma.InputError, match='tank/orientation: y is NaN; ignored'):
        ma.quaternion_from_msg(types.Quaternion(x=0.0, y=math.nan, z=0.0, w=1.0),
                               'tank/orientation')
    with pytest.raises(ma.InputError, match='quaternion: w is infinite; ignored'):
        ma.quaternion_from_msg(types.Quaternion(x=0.0, y=0.0, z=0.0, w=math.inf))
    with pytest.raises(ma.InputError, match='quaternion has zero norm'):
        ma.quaternion_from_xyzw([1e-12, 0.0, 0.0, 0.0])


@pytest.mark.parametrize('backend', BACKENDS)
def test_vector_point_twist_validation(backend: str) -> None:
    """Vectors, points and twists convert to float64 and reject NaN/inf naming the component."""
    types = _types(backend)
    v = ma.vector3_from_msg(types.Vector3(x=1.0, y=2.0, z=3.0), 'gravity')
    np.testing.assert_array_equal(v, [1.0, 2.0, 3.0])
    assert v.dtype == np.float64
    with pytest.raises(ma.InputError, match='gravity: y is NaN; ignored'):
        ma.vector3_from_msg(types.Vector3(x=1.0, y=math.nan, z=3.0), 'gravity')
    with pytest.raises(ma.InputError, match='target: z is infinite; ignored'):
        ma.point_from_msg(types.Point(x=0.0, y=0.0, z=-math.inf), 'target')
    twist = types.Twist(linear=types.Vector3(x=0.1, y=0.0, z=0.0),
                        angular=types.Vector3(x=0.0, y=0.0, z=0.5))
    lin, ang = ma.twist_from_msg(twist, 'tank/twist')
    np.testing.assert_array_equal(lin, [0.1, 0.0, 0.0])
    np.testing.assert_array_equal(ang, [0.0, 0.0, 0.5])
    twist.angular.x = math.nan
    with pytest.raises(ma.InputError, match=r'tank/twist\.angular: x is NaN; ignored'):
        ma.twist_from_msg(twist, 'tank/twist')


@pytest.mark.parametrize('backend', BACKENDS)
def test_pose_stamped(backend: str) -> None:
    """pose_stamped normalises the quaternion and rejects non-finite positions."""
    types = _types(backend)
    hdr = ma.header(types, 'world', 3)
    msg = ma.pose_stamped(types, hdr, [1.0, 2.0, 3.0], [0.0, 0.0, 0.0, 4.0])
    assert msg.header.frame_id == 'world'
    assert (msg.pose.position.x, msg.pose.orientation.w) == (1.0, 1.0)
    with pytest.raises(ma.InputError, match='pose/position: x is NaN'):
        ma.pose_stamped(types, hdr, [math.nan, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0])


# -- stamps ------------------------------------------------------------------------------------

@pytest.mark.parametrize('backend', BACKENDS)
def test_stamps(backend: str) -> None:
    """Time from ns/seconds splits correctly, rounds with carry, and rejects bad times."""
    types = _types(backend)
    t = ma.time_from_ns(types, 1_700_000_000_123_456_789)
    assert (t.sec, t.nanosec) == (1_700_000_000, 123_456_789)
    assert ma.ns_from_time(t) == 1_700_000_000_123_456_789
    t = ma.time_from_sec(types, 1.9999999999)
    assert (t.sec, t.nanosec) == (2, 0)
    t = ma.time_from_sec(types, 12.25)
    assert (t.sec, t.nanosec) == (12, 250_000_000)
    t = ma.time_from_sec(types, 1_700_000_000.5)
    assert (t.sec, t.nanosec) == (1_700_000_000, 500_000_000)
    t = ma.time_from_ns(types, 999_999_999)
    assert (t.sec, t.nanosec) == (0, 999_999_999)
    d = ma.duration_from_sec(types, 0.75)
    assert (d.sec, d.nanosec) == (0, 750_000_000)
    assert ma.ns_from_time(ma.duration_from_ns(types, 5)) == 5
    hdr = ma.header(types, 'world', 2_500_000_000)
    assert (hdr.frame_id, hdr.stamp.sec, hdr.stamp.nanosec) == ('world', 2, 500_000_000)
    for bad in (-1, 2**31 * 10**9):
        with pytest.raises(ma.InputError, match='time: '):
            ma.time_from_ns(types, bad)
    for bad_s in (math.nan, math.inf, -0.5):
        with pytest.raises(ma.InputError, match='time: '):
            ma.time_from_sec(types, bad_s)
    with pytest.raises(ma.InputError, match='must be an integer'):
        ma.time_from_ns(types, 1.5)  # type: ignore[arg-type]


# -- timing (printed, never asserted) ------------------------------------------------------------

@pytest.mark.parametrize('backend', BACKENDS)
def test_print_build_times(backend: str) -> None:
    """Print build times of a 100k-point cloud and sphere list (informative, no assertion)."""
    types = _types(backend)
    n = 100_000
    rng = np.random.default_rng(0)
    pos = rng.random((n, 3))
    speed = rng.random(n)
    rgb = ma.colormap(speed, 0.0, 1.0)
    diam = np.where(rng.random(n) < 0.5, 0.01, 0.02)
    rgba = np.concatenate([rgb, np.full((n, 1), 255, np.uint8)], axis=1)
    hdr = ma.header(types, 'world', 0)

    def best(fn: object, repeat: int = 3) -> float:
        times = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
        return min(times) * 1e3

    cloud_ms = best(lambda: ma.particle_cloud(types, hdr, pos, rgb=rgb, speed=speed))
    spheres_ms = best(lambda: ma.sphere_lists(types, hdr, pos, diam, rgba))
    print(f'\n[{backend}] 100k-point cloud {cloud_ms:.1f} ms, '
          f'100k-point sphere lists {spheres_ms:.1f} ms')
