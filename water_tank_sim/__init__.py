"""water_tank_sim: a tank of water-like particles for ROS 2."""

import os

# Registers every scene (and its config defaults); loads no Numba kernel.
from . import scenes  # noqa: F401

# Numba's OpenMP layer spin-waits by default; on a shared 2-core machine (a node and its
# subscribers, CI) a spinning worker that lost its core stalls a parallel kernel for tens of
# milliseconds. Passive waiting costs nothing measurable here and removes those stalls. (Read
# when the threading layer starts, at the first parallel kernel, not at import.)
os.environ.setdefault('OMP_WAIT_POLICY', 'PASSIVE')
