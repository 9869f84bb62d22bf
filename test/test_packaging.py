"""The package builds the ROS way (ament_python with colcon) and its executables run."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
COLCON = Path(sys.executable).with_name('colcon')


def test_package_xml_is_format3_ament_python():
    """package.xml: format 3, ament_python build type, exec_depends on what the node imports."""
    root = ET.parse(ROOT / 'package.xml').getroot()
    assert root.get('format') == '3'
    assert root.findtext('name') == 'water_tank_sim'
    assert root.find('export/build_type').text == 'ament_python'
    deps = {e.text for e in root.findall('exec_depend')}
    for pkg in ('rclpy', 'sensor_msgs', 'visualization_msgs', 'geometry_msgs', 'std_srvs',
                'diagnostic_msgs', 'rosgraph_msgs'):
        assert pkg in deps
    assert (ROOT / 'resource' / 'water_tank_sim').exists()


@pytest.mark.skipif(not COLCON.exists(), reason='colcon is installed by make (requirements.txt)')
def test_colcon_build_installs_executables(tmp_path):
    """`colcon build` puts the executables in install/<pkg>/lib/<pkg> and they run."""
    src = tmp_path / 'src' / 'water_tank_sim'
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(
        '.venv', '.git', 'build', 'install', 'log', '__pycache__', '*.egg-info', 'out'))
    subprocess.run([str(COLCON), 'build'], cwd=tmp_path, check=True, capture_output=True,
                   timeout=300)
    lib = tmp_path / 'install' / 'water_tank_sim' / 'lib' / 'water_tank_sim'
    assert {'water_tank_sim', 'water-tank-sim', 'water-tank', 'slosh_damper'} <= {
        p.name for p in lib.iterdir()}
    share = tmp_path / 'install' / 'water_tank_sim' / 'share'
    assert (share / 'ament_index' / 'resource_index' / 'packages' / 'water_tank_sim').exists()
    assert (share / 'water_tank_sim' / 'package.xml').exists()
    site = next((tmp_path / 'install' / 'water_tank_sim' / 'lib').glob('python3*/site-packages'))
    env = dict(os.environ, PYTHONPATH=str(site))
    out = subprocess.run([str(lib / 'water-tank'), 'scenes'], env=env, capture_output=True,
                         text=True, check=True, cwd=tmp_path)
    assert 'cube_drop' in out.stdout
    code = 'import water_tank_sim; print(water_tank_sim.__file__)'
    probe = subprocess.run([sys.executable, '-c', code],
                           env=env, capture_output=True, text=True, check=True, cwd=tmp_path)
    assert probe.stdout.startswith(str(site))
