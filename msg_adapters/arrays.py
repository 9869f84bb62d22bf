"""std_msgs multi-arrays <-> numpy (named one-dimensional arrays of numbers)."""
from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .errors import InputError
from .types import MessageTypes

__all__ = ['float64_array', 'float64_array_to_numpy']


def float64_array(types: MessageTypes, values: ArrayLike, label: str) -> Any:
    """Build a one-dimensional ``std_msgs/msg/Float64MultiArray``.

    Args:
        types: message classes of the backend.
        values: (k,) numbers.
        label: the dimension's label, naming the entries (e.g. ``'x=0.5,y=0;x=-0.5,y=0'``).

    Returns:
        The array message: one dimension of size k and stride k, data_offset 0.
    """
    data = np.ascontiguousarray(values, dtype=np.float64).reshape(-1)
    cls = types.message_class('std_msgs/msg/Float64MultiArray')
    layout = types.message_class('std_msgs/msg/MultiArrayLayout')
    dim = types.message_class('std_msgs/msg/MultiArrayDimension')
    k = len(data)
    lay = layout(dim=[dim(label=label, size=k, stride=k)], data_offset=0)
    if types.backend == 'rosbags':
        return cls(layout=lay, data=data.copy())
    return cls(layout=lay, data=[float(v) for v in data])


def float64_array_to_numpy(msg: Any, what: str = 'array') -> tuple[np.ndarray, str]:
    """The data and first dimension label of a one-dimensional Float64MultiArray.

    Raises:
        InputError: the layout does not describe the data.
    """
    data = np.asarray(msg.data, dtype=np.float64).reshape(-1)
    dims = list(msg.layout.dim)
    label = dims[0].label if dims else ''
    off = int(msg.layout.data_offset)
    if dims and off + int(dims[0].size) > len(data):
        text = f'{what}: layout says {dims[0].size} values from {off}, data has {len(data)}'
        raise InputError(text)
    if dims:
        data = data[off:off + int(dims[0].size)]
    return data, label
