"""The water's depth-coloured cloud, written by one kernel into the message, has the bytes of
the straightforward numpy build: column tops by sorting, np.interp colours, einsum speeds,
float32 casts and a structured array."""

import subprocess
import sys

import numpy as np
import pytest

import msg_adapters as ma
from water_tank_sim import outputs
from water_tank_sim.fluids import measures
from water_tank_sim.simulator import Simulator

BACKENDS = [ma.rosbags_types(), ma.rclpy_types()]


def _reference(sim, fields):
    """(data bytes, is_dense, [(name, offset, datatype)]) of the cloud, in numpy."""
    st = sim.state
    n = st.n
    pos, vel = st.pos[:n], st.vel[:n]
    tops, bin_of = measures._column_tops(pos, measures.SURFACE_CELL * sim.fluid.spacing)
    depth = pos[tops[bin_of], 2] - pos[:, 2]
    deepest = depth.max()
    vals = depth / deepest if deepest > 0.0 else np.zeros(n)
    cmap = measures.DEPTH_MAP
    rgb = np.rint(np.stack([np.interp(vals, cmap[:, 0], cmap[:, c]) for c in (1, 2, 3)],
                           axis=1)).astype(np.uint32)
    columns = {'x': pos[:, 0].astype(np.float32), 'y': pos[:, 1].astype(np.float32),
               'z': pos[:, 2].astype(np.float32),
               'rgb': ((rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]).view(np.float32)}
    if 'speed' in fields:
        columns['speed'] = np.sqrt(np.einsum('ij,ij->i', vel, vel)).astype(np.float32)
    if 'velocity' in fields:
        for c, name in enumerate(('vx', 'vy', 'vz')):
            columns[name] = vel[:, c].astype(np.float32)
    if 'id' in fields:
        columns['id'] = st.ids[:n].astype(np.uint32)
    names = list(columns)
    rec = np.zeros(n, dtype={'names': names, 'formats': ['<' + columns[k].dtype.str[1:]
                                                          for k in names],
                             'offsets': [4 * i for i in range(len(names))],
                             'itemsize': 4 * len(names)})
    for k in names:
        rec[k] = columns[k]
    dense = all(np.isfinite(columns[k]).all() for k in names if k != 'rgb' and k != 'id')
    codes = {'f': 7, 'u': 6}
    layout = [(k, 4 * i, codes[columns[k].dtype.kind]) for i, k in enumerate(names)]
    return rec.tobytes(), dense, layout


def _check(sim, fields, color_mode='auto'):
    for types in BACKENDS:
        msg = outputs.particle_cloud(types, ma.header(types, 'world', 0), sim, fields,
                                     color_mode, 2.0)
        data, dense, layout = _reference(sim, fields)
        assert bytes(np.asarray(memoryview(msg.data)).tobytes()) == data
        assert msg.is_dense == dense
        assert [(f.name, f.offset, f.datatype) for f in msg.fields] == layout
        assert (msg.width, msg.point_step, msg.row_step) == (
            sim.state.n, 4 * len(layout), 4 * len(layout) * sim.state.n)
        # the separate passes (the path of every other colouring) agree too
        cols = outputs.particle_columns(sim, fields, color_mode, 2.0)
        other = ma.particle_cloud(types, msg.header, cols.pop('pos'), **cols)
        assert np.asarray(memoryview(other.data)).tobytes() == data


@pytest.mark.parametrize('scene', ['dam_break', 'dam_break_pbf'])
def test_depth_cloud_bytes_equal_numpys(scene):
    """At rest, in motion, with extra fields; deepest-first and spray alike."""
    sim = Simulator(scene=scene)
    assert sim.fluid is not None and sim.cfg.fluid_color == 'depth'
    _check(sim, ('rgb', 'speed'))
    sim.run(0.25)
    _check(sim, ('rgb', 'speed'))
    _check(sim, ('rgb',), 'depth')
    _check(sim, ('rgb', 'speed', 'velocity', 'id'))


def test_depth_cloud_tilted_one_layer_and_odd_values():
    """A tilted tank; one layer (every depth 0); a NaN and an infinite speed (not dense)."""
    sim = Simulator(scene='tilt', tilt_time=0.0)
    sim.run(0.2)
    _check(sim, ('rgb', 'speed'))
    st = sim.state
    n = st.n
    pos = st.pos[:n].copy()
    st.pos[:n, 2] = 0.1
    _check(sim, ('rgb', 'speed'))
    st.pos[:n] = pos
    st.vel[3] = (np.nan, 0.0, 0.0)
    st.vel[4] = (1e200, 0.0, 0.0)
    _check(sim, ('rgb', 'speed'))


def test_nan_position_writes_nothing():
    """The kernel refuses a non-finite position (its bins would be undefined) before writing
    anything; particle_cloud then takes the separate passes."""
    sim = Simulator(scene='dam_break')
    n = sim.state.n
    sim.state.pos[5, 2] = np.nan
    words = np.zeros((n, 5), np.uint32)
    assert sim.fluid.depth_cloud(words.view(np.float32), words, 4) == -1
    assert not words.any()


def test_heap_policy_is_set_on_glibc():
    """node.main's malloc thresholds take (Linux with glibc, this project's target)."""
    code = 'from water_tank_sim import heap; raise SystemExit(0 if heap.keep_freed_memory() else 1)'
    assert subprocess.run([sys.executable, '-c', code], check=False).returncode == 0


def test_column_depths_survive_a_nan_and_a_far_particle():
    """A NaN position gets a NaN depth and a particle a kilometre away does not grow the bin
    table without bound; the others keep their depth below their column's top."""
    from water_tank_sim import cloudcols

    pos = np.array([[0.0, 0.0, 0.0], [0.001, 0.0, 0.2], [np.nan, 0.0, 0.1],
                    [1000.0, 0.0, 0.5]])
    out = np.empty(4)
    cloudcols.column_depths(pos, 0.01, out)
    assert np.isnan(out[2])
    assert out[0] == pytest.approx(0.2) and out[1] == 0.0 and out[3] == 0.0
    cloudcols.column_depths(np.full((3, 3), np.nan), 0.01, out)
    assert np.isnan(out[:3]).all()
