"""numpy <-> ROS message conversion, for rclpy and rosbags message classes alike."""
from __future__ import annotations

from .arrays import float64_array, float64_array_to_numpy
from .colors import COLORMAP_LEVELS, COLORMAPS, ColormapName, colormap, colormap_table
from .errors import AdapterError, CloudError, InputError
from .geometry import (
    point_from_msg,
    pose,
    pose_from_msg,
    pose_stamped,
    quaternion_from_msg,
    quaternion_from_xyzw,
    safe_norm,
    twist_from_msg,
    vector3_from_msg,
    wrench_stamped,
)
from .markers import TankStyle, delete_all_marker, marker, sphere_lists, tank_markers
from .pointcloud import (
    DATATYPE_NAMES,
    RGB_FIELD,
    cloud_buffer,
    cloud_from_arrays,
    cloud_from_buffer,
    cloud_layout,
    cloud_to_arrays,
    pack_rgb,
    particle_cloud,
    unpack_rgb,
)
from .stamps import (
    duration_from_ns,
    duration_from_sec,
    header,
    ns_from_time,
    time_from_ns,
    time_from_sec,
)
from .types import Backend, MessageTypes, rclpy_types, rosbags_types

__all__ = [
    'COLORMAPS',
    'COLORMAP_LEVELS',
    'DATATYPE_NAMES',
    'RGB_FIELD',
    'AdapterError',
    'Backend',
    'CloudError',
    'ColormapName',
    'InputError',
    'MessageTypes',
    'cloud_buffer',
    'cloud_from_arrays',
    'cloud_from_buffer',
    'cloud_layout',
    'cloud_to_arrays',
    'colormap',
    'colormap_table',
    'delete_all_marker',
    'float64_array',
    'float64_array_to_numpy',
    'duration_from_ns',
    'duration_from_sec',
    'header',
    'marker',
    'ns_from_time',
    'pack_rgb',
    'particle_cloud',
    'point_from_msg',
    'pose',
    'pose_from_msg',
    'pose_stamped',
    'quaternion_from_msg',
    'quaternion_from_xyzw',
    'rclpy_types',
    'rosbags_types',
    'safe_norm',
    'sphere_lists',
    'TankStyle',
    'tank_markers',
    'time_from_ns',
    'time_from_sec',
    'twist_from_msg',
    'unpack_rgb',
    'vector3_from_msg',
    'wrench_stamped',
]
