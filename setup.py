"""ament_python / setuptools build of water_tank_sim."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'water_tank_sim'

setup(
    name=PACKAGE,
    version='0.1.0',
    # The installed packages only: benchmarks/ and test/ stay in the checkout.
    packages=find_packages(include=[PACKAGE, f'{PACKAGE}.*', 'msg_adapters', 'msg_adapters.*']),
    package_data={PACKAGE: ['fluids/data/*.csv']},
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
        (f'share/{PACKAGE}/config', glob('config/*')),
    ],
    install_requires=['setuptools', 'numpy', 'numba'],
    # `pip install -e '.[peers]'`: SPlisHSPlasH for `water-tank bench perf`'s peer rows (its
    # import needs the system libGLdispatch.so.0: apt-get install libglvnd0), MuJoCo (mujoco)
    # and PyBullet (pybullet) for its balls_peers rows (benchmarks/ball_peers.py), Taichi
    # (taichi, its MLS-MPM) and Genesis (genesis-world with torch, its SPH and MPM liquids) for
    # its mpm_peers rows (benchmarks/mpm_peers.py); not in make test. Genesis is ~3 GB with
    # torch (the CPU wheel is enough): it can live in a venv of its own, named to the bench by
    # --peer-python genesis=PATH.
    extras_require={'peers': ['pysplishsplash==2.19.*', 'mujoco', 'pybullet', 'taichi',
                              'genesis-world', 'torch']},
    zip_safe=True,
    maintainer='water_tank_sim developers',
    maintainer_email='dev@water-tank-sim.invalid',
    description='Particle water tank simulator for ROS 2 (Numba core, rclpy node, rosbag2 bags).',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            f'{PACKAGE} = {PACKAGE}.node:main',
            f'water-tank-sim = {PACKAGE}.node:main',
            f'water-tank = {PACKAGE}.cli:main',
            # an example closed loop on the node's topics (tank/gauges in, tank/cmd_vel out)
            f'slosh_damper = {PACKAGE}.slosh_damper:main',
        ],
    },
)
