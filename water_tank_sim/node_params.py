"""Parameters of the ROS node that are not simulator configuration (frames, output, recording)."""

from __future__ import annotations

from .config import ParamSpec

# Same table format as config.SPECS: the node declares one ROS parameter per entry.
NODE_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec('frame_id', 'world', 'frame of particles, tank pose and markers (the world frame)',
              live=True),
    ParamSpec('tank_frame', 'tank', "frame of tank/wrench: the tank's body frame, origin at the "
              'tank centre', live=True),
    ParamSpec('publish_clock', False, 'publish /clock and stamp everything with sim time',
              live=True),
    ParamSpec('color_mode', 'auto', 'particle colours: auto (balls by speed, water by the '
              "scene's fluid_color), speed, depth below the surface, or height",
              choices=('auto', 'speed', 'depth', 'height'), live=True),
    ParamSpec('color_max', 2.0, 'speed [m/s] or depth [m] at the top of the colour map',
              lo=1e-6, hi=1000.0, live=True),
    ParamSpec('cloud_fields', 'rgb,speed', 'comma-separated particle cloud fields after x,y,z: '
              'rgb, speed, velocity (vx,vy,vz), id, radius, spin (|omega| of a ball [rad/s])',
              live=True),
    ParamSpec('status_period', 1.0, 'seconds between status log lines and diagnostics (0 = off)',
              lo=0.0, hi=3600.0, live=True),
    ParamSpec('record', '', 'record to this rosbag2 directory (empty: no recording)'),
    ParamSpec('record_storage', 'mcap', 'bag storage plugin', choices=('mcap', 'sqlite3')),
    ParamSpec('record_version', 9, 'rosbag2 metadata version (8 for Humble readers)', lo=8,
              hi=9),
    ParamSpec('record_split_size', 0, 'start a new bag file after this many bytes (0 = never)',
              lo=0, hi=2**62),
    ParamSpec('record_split_duration', 0.0, 'start a new bag file after this much sim time '
              '[s] (0 = never)', lo=0.0, hi=1e9),
    ParamSpec('foxglove_port', 0, 'serve the outputs, inputs, services and parameters to '
              'Foxglove on this WebSocket port (0 = off; 8765 is what Foxglove suggests)',
              lo=0, hi=65535),
    ParamSpec('foxglove_host', '127.0.0.1', 'address the Foxglove server binds (127.0.0.1: this '
              'machine only; 0.0.0.0 serves every network the machine is on)'),
)

CLOUD_FIELD_CHOICES = ('rgb', 'speed', 'velocity', 'id', 'radius', 'spin')


def parse_cloud_fields(text: str) -> tuple[str, ...]:
    """'rgb,speed' -> ('rgb', 'speed'); raises ValueError naming an unknown field."""
    names = tuple(s.strip() for s in str(text).split(',') if s.strip())
    bad = [s for s in names if s not in CLOUD_FIELD_CHOICES]
    if bad:
        msg = (f'cloud_fields: unknown field(s) {", ".join(bad)}; choose from '
               f'{", ".join(CLOUD_FIELD_CHOICES)}')
        raise ValueError(msg)
    return names
