"""What the simulator publishes, built for any message backend (rclpy or rosbags)."""

from __future__ import annotations

import sys
from typing import Any

import numpy as np

import msg_adapters as ma

from . import cloudcols, gauges
from .simulator import Simulator

SPEED_MAP = 'viridis'
DEPTH_MAP = 'blues'


def particle_rgb(sim: Simulator, color_mode: str, color_max: float,
                 speed: np.ndarray | None = None) -> np.ndarray:
    """(n, 3) uint8 colours. 'auto': balls by speed, water by the fluid model's own colouring
    (depth below its free surface, or speed: cfg.fluid_color). ``speed``: |v| [m/s] if the
    caller has it already."""
    if sim.fluid is not None and color_mode in ('auto', 'depth', 'speed'):
        return sim.fluid.colors(None if color_mode == 'auto' else color_mode)
    mode = 'speed' if color_mode == 'auto' else color_mode
    cmap = SPEED_MAP if mode == 'speed' else DEPTH_MAP
    values = speed if mode == 'speed' and speed is not None else particle_scalar(sim, mode)
    return ma.colormap(values, 0.0, color_max, cmap)


def speeds(sim: Simulator) -> np.ndarray:
    """(n,) |v| [m/s] of the live particles."""
    v = sim.state.vel[:sim.state.n]
    return np.sqrt(np.einsum('ij,ij->i', v, v))  # 6x np.linalg.norm(v, axis=1) here


def particle_scalar(sim: Simulator, mode: str) -> np.ndarray:
    """Per-particle value that colours the cloud.

    Modes: 'speed' |v| [m/s]; 'depth' below the highest particle [m, world z]; 'height' above
    the tank's lowest vertex [m, world z].
    """
    st = sim.state
    n = st.n
    if mode == 'speed':
        return speeds(sim)
    z = st.pos[:n, 2]
    if mode == 'depth':
        return (z.max() - z) if n else z
    lowest = float(sim.tank.to_world(sim.tank.vertices)[:, 2].min())
    return z - lowest


def particle_columns(sim: Simulator, fields: tuple[str, ...], color_mode: str,
                     color_max: float) -> dict[str, Any]:
    """Keyword arguments of msg_adapters.particle_cloud for the live particles (id order)."""
    st = sim.state
    n = st.n
    out: dict[str, Any] = {'pos': st.pos[:n]}
    if 'rgb' in fields and sim.fluid is None and color_mode in ('auto', 'speed'):
        # Balls coloured by speed (the default): speed and colour in one pass.
        speed32 = np.empty(n, np.float32)
        rgb = np.empty(n, np.uint32)
        cloudcols.speed_colors(st.vel, n, 0.0, float(color_max), ma.COLORMAP_LEVELS,
                               ma.colormap_table(SPEED_MAP), speed32, rgb)
        out['rgb'] = rgb
        if 'speed' in fields:
            out['speed'] = speed32
    else:
        speed = speeds(sim) if 'speed' in fields else None  # once, for field and colours
        if 'rgb' in fields:
            out['rgb'] = particle_rgb(sim, color_mode, color_max, speed)
        if speed is not None:
            out['speed'] = speed.astype(np.float32)
    extra = extra_columns(sim, fields)
    if extra:
        out['extra'] = extra
    return out


def extra_columns(sim: Simulator, fields: tuple[str, ...]) -> dict[str, np.ndarray]:
    """The cloud's columns after x, y, z, rgb, speed that ``fields`` asks for, in order."""
    st = sim.state
    n = st.n
    extra: dict[str, np.ndarray] = {}
    if 'velocity' in fields:
        for c, name in enumerate(('vx', 'vy', 'vz')):
            extra[name] = st.vel[:n, c].astype(np.float32)
    if 'id' in fields:
        extra['id'] = st.ids[:n].astype(np.uint32)
    if 'radius' in fields:
        extra['radius'] = st.radius[:n].astype(np.float32)
    if 'spin' in fields:  # angular speed |omega| [rad/s]
        w = st.omega[:n]
        extra['spin'] = np.sqrt(np.einsum('ij,ij->i', w, w)).astype(np.float32)
    return extra


def particle_cloud(types: ma.MessageTypes, header: Any, sim: Simulator,
                   fields: tuple[str, ...], color_mode: str, color_max: float) -> Any:
    """The `particles` PointCloud2 (world frame positions, stable id order)."""
    msg = _depth_cloud(types, header, sim, fields, color_mode)
    if msg is not None:
        return msg
    cols = particle_columns(sim, fields, color_mode, color_max)
    pos = cols.pop('pos')
    return ma.particle_cloud(types, header, pos, **cols)


def _depth_cloud(types: ma.MessageTypes, header: Any, sim: Simulator, fields: tuple[str, ...],
                 color_mode: str) -> Any:
    """The cloud of water coloured by depth (the default), its records written by one kernel
    straight into the message's data; None when that is not the cloud asked for (the
    columns of particle_columns then). Same bytes as particle_columns + ma.particle_cloud:
    the kernel computes each number their way (test_water_cloud checks it)."""
    fluid = sim.fluid
    st = sim.state
    n = st.n
    if (fluid is None or 'rgb' not in fields or n == 0 or sys.byteorder != 'little'
            or fluid.ctx.state is not st
            or (fluid.ctx.cfg.fluid_color if color_mode == 'auto' else color_mode) != 'depth'):
        return None
    f4 = np.dtype('<f4')
    extra = extra_columns(sim, fields)
    layout = ma.cloud_layout([('x', f4), ('y', f4), ('z', f4), (ma.RGB_FIELD, f4)]
                             + ([('speed', f4)] if 'speed' in fields else [])
                             + [(name, arr.dtype) for name, arr in extra.items()])
    data, view = ma.cloud_buffer(types, layout, n)
    words = view.view(np.uint32).reshape(n, layout.itemsize // 4)
    dense = fluid.depth_cloud(words.view(np.float32), words,
                              4 if 'speed' in fields else -1)
    if dense < 0:
        return None
    points = view.view(layout)
    for name, arr in extra.items():
        points[name] = arr
        if dense and arr.dtype.kind == 'f':
            dense = int(np.isfinite(arr).all())
    del points, words, view  # the container alone holds the bytes now
    return ma.cloud_from_buffer(types, header, data, layout, n, bool(dense))


def particle_spheres(types: ma.MessageTypes, header: Any, sim: Simulator, color_mode: str,
                     color_max: float) -> list[Any]:
    """SPHERE_LIST markers with true diameters, one per distinct radius."""
    st = sim.state
    n = st.n
    rgb = particle_rgb(sim, color_mode, color_max)
    rgba = np.concatenate([rgb, np.full((n, 1), 255, dtype=np.uint8)], axis=1)
    return ma.sphere_lists(types, header, st.pos[:n], 2.0 * st.radius[:n], rgba)


def tank_markers(types: ma.MessageTypes, header: Any, sim: Simulator) -> Any:
    """The tank's wireframe and translucent walls at its pose."""
    tk = sim.tank
    return ma.tank_markers(types, header, tk.vertices, tk.edges, tk.faces, tk.position,
                           tk.orientation)


def tank_pose(types: ma.MessageTypes, header: Any, sim: Simulator) -> Any:
    """The tank pose (PoseStamped) in the world frame."""
    return ma.pose_stamped(types, header, sim.tank.position, sim.tank.orientation)


def tank_wrench(types: ma.MessageTypes, header: Any, sim: Simulator) -> Any:
    """The contents' wrench on the tank (WrenchStamped): force [N] and torque [N m] about the
    tank centre in tank axes, the last tick's mean (header: the tank frame)."""
    return ma.wrench_stamped(types, header, sim.wrench.force, sim.wrench.torque)


def gauge_array(types: ma.MessageTypes, header: Any, sim: Simulator) -> Any:
    """The wave gauges (Float64MultiArray): free-surface height above the floor [m] at each
    point of cfg.gauges; the dimension's label names them, 'x=..,y=..' [m, tank frame],
    separated by ';'."""
    label = ';'.join(gauges.gauge_names(sim.cfg.gauges))
    return ma.float64_array(types, sim.gauge_heights(), label)


def diagnostic_values(sim: Simulator, extra: dict[str, Any]) -> list[tuple[str, str]]:
    """(key, value) strings for the diagnostics status: the simulator's measures plus extra."""
    m = sim.metrics(overlap=False)
    # The balls' worst overlap from the solver's own pair list (no neighbour search per status).
    m['max_overlap'] = sim.contact_overlap()
    keys = ('particles', 'sim_time', 'steps', 'substeps', 'kinetic_energy', 'max_speed',
            'finite', 'contained', 'max_wall_penetration')
    out = [(k, _fmt(m[k])) for k in keys]
    for k, v in m.items():
        if k not in keys and k not in ('scene', 'components', 'com_world', 'com_tank'):
            out.append((k, _fmt(v)))
    out.extend((k, _fmt(v)) for k, v in extra.items())
    return out


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, float):
        return f'{v:.6g}'
    if isinstance(v, (list, tuple)):
        return ','.join(_fmt(x) for x in v)
    return str(v)
