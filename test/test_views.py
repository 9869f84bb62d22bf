"""The shipped RViz2 config and Foxglove layout name only topics and types the node publishes."""

from __future__ import annotations

import ast
import json
import re
from pathlib import Path

import numpy as np
import pytest
from ruamel.yaml import YAML

import msg_adapters as ma
from water_tank_sim import node, outputs
from water_tank_sim.node_params import NODE_SPECS, parse_cloud_fields
from water_tank_sim.simulator import Simulator

ROOT = Path(__file__).resolve().parents[1]
RVIZ = ROOT / 'config' / 'water_tank.rviz'
FOXGLOVE = ROOT / 'config' / 'water_tank.foxglove.json'
# RViz2 display class -> the message type it subscribes to.
RVIZ_TYPES = {
    'rviz_default_plugins/PointCloud2': 'sensor_msgs/msg/PointCloud2',
    'rviz_default_plugins/MarkerArray': 'visualization_msgs/msg/MarkerArray',
    'rviz_default_plugins/Marker': 'visualization_msgs/msg/Marker',
    'rviz_default_plugins/Pose': 'geometry_msgs/msg/PoseStamped',
}
RVIZ_RELIABILITY = {'Reliable': 'RELIABLE', 'Best Effort': 'BEST_EFFORT'}
RVIZ_DURABILITY = {'Volatile': 'VOLATILE', 'Transient Local': 'TRANSIENT_LOCAL'}


def node_publishers() -> dict[str, tuple[str, str]]:
    """Topic name -> (ROS type, QoS helper) of every create_publisher call in node.py."""
    tree = ast.parse(Path(node.__file__).read_text('utf8'))
    package = {}
    for stmt in ast.walk(tree):
        if isinstance(stmt, ast.ImportFrom) and stmt.module and stmt.module.endswith('.msg'):
            for alias in stmt.names:
                package[alias.name] = stmt.module.split('.')[0]
    pubs = {}
    for call in ast.walk(tree):
        if (isinstance(call, ast.Call) and isinstance(call.func, ast.Attribute)
                and call.func.attr == 'create_publisher'):
            cls, name, qos = call.args[:3]
            pubs[name.value] = (f'{package[cls.id]}/msg/{cls.id}', qos.func.id)
    return pubs


PUBLISHERS = node_publishers()


def published(topic: str) -> tuple[str, str]:
    """(type, qos helper) of a topic as a viewer names it (absolute in the root namespace)."""
    assert topic.startswith('/'), f'{topic}: use the absolute name'
    key = topic[1:]
    assert key in PUBLISHERS or topic in PUBLISHERS, f'{topic} is not published by the node'
    return PUBLISHERS.get(key) or PUBLISHERS[topic]


def rviz_displays(tree: dict) -> list[dict]:
    """Every display, groups flattened."""
    out = []
    todo = list(tree['Visualization Manager']['Displays'])
    while todo:
        d = todo.pop(0)
        todo.extend(d.get('Displays', []))
        out.append(d)
    return out


@pytest.fixture(scope='module')
def rviz() -> dict:
    """The RViz2 config as YAML."""
    return YAML(typ='safe').load(RVIZ.read_text('utf8'))


@pytest.fixture(scope='module')
def foxglove() -> dict:
    """The Foxglove layout."""
    return json.loads(FOXGLOVE.read_text('utf8'))


def test_node_publishes_what_the_views_expect():
    """The publisher table read from node.py has the outputs the views show."""
    assert PUBLISHERS['particles'] == ('sensor_msgs/msg/PointCloud2', 'qos_default')
    assert PUBLISHERS['tank/markers'] == ('visualization_msgs/msg/MarkerArray', 'qos_latched')
    assert PUBLISHERS['particles/markers'][0] == 'visualization_msgs/msg/Marker'
    assert PUBLISHERS['tank/pose'][0] == 'geometry_msgs/msg/PoseStamped'
    assert PUBLISHERS['diagnostics'][0] == 'diagnostic_msgs/msg/DiagnosticArray'
    assert PUBLISHERS['tank/wrench'][0] == 'geometry_msgs/msg/WrenchStamped'
    assert PUBLISHERS['tank/gauges'][0] == 'std_msgs/msg/Float64MultiArray'


def test_layout_outputs_are_the_node_publishers():
    """bags.layout.OUTPUTS (what the Foxglove servers advertise and the bags record) has the
    type of the node's publisher of that name, for every output."""
    from water_tank_sim.bags.layout import OUTPUTS

    for t in OUTPUTS:
        assert PUBLISHERS[t.key][0] == t.msgtype, t.key
    assert {'tank/wrench', 'tank/gauges'} <= {t.key for t in OUTPUTS}


def test_rviz_topics_types_and_qos_match_the_publishers(rviz):
    """Every display with a topic subscribes to a published topic of its type, with the
    publisher's reliability, durability and depth."""
    assert rviz['Visualization Manager']['Global Options']['Fixed Frame'] == 'world'
    seen = {}
    for d in rviz_displays(rviz):
        if 'Topic' not in d:
            continue
        topic = d['Topic']
        msgtype, qos_name = published(topic['Value'])
        assert RVIZ_TYPES[d['Class']] == msgtype, d['Name']
        qos = getattr(node, qos_name)()
        assert RVIZ_RELIABILITY[topic['Reliability Policy']] == qos.reliability.name
        assert RVIZ_DURABILITY[topic['Durability Policy']] == qos.durability.name
        assert topic['History Policy'] == 'Keep Last'
        assert topic['Depth'] == qos.depth
        seen[topic['Value']] = d
    cloud = seen['/particles']
    assert cloud['Class'] == 'rviz_default_plugins/PointCloud2' and cloud['Enabled']
    assert cloud['Color Transformer'] == 'RGB8'  # reads the packed rgb field
    assert 'rgb' in parse_cloud_fields({s.name: s.default for s in NODE_SPECS}['cloud_fields'])
    assert cloud['Size (m)'] == pytest.approx(2 * Simulator().cfg.radius)
    tank = seen['/tank/markers']
    assert tank['Class'] == 'rviz_default_plugins/MarkerArray' and tank['Enabled']
    assert tank['Topic']['Durability Policy'] == 'Transient Local'
    spheres = seen['/particles/markers']
    assert spheres['Class'] == 'rviz_default_plugins/Marker'
    assert spheres['Enabled'] is False and spheres['Value'] is False


def _path_steps(path: str) -> tuple[str, list[tuple[str, tuple[str, str] | None]]]:
    """A Foxglove message path as its topic and (field, (filter field, filter value)) steps,
    e.g. '/d.status[0].values[:]{key=="x"}.value'."""
    topic, _, rest = path.partition('.')
    steps = []
    for part in rest.split('.'):
        m = re.fullmatch(r'(\w+)(\[[^\]]*\])?(?:\{(\w+)=="([^"]*)"\})?', part)
        assert m, f'{path}: cannot read {part!r}'
        steps.append((m.group(1), (m.group(3), m.group(4)) if m.group(3) else None))
    return topic, steps


def _walk_fields(msgtype: str, steps: list[tuple[str, tuple[str, str] | None]],
                 leaf: list[str] | None = None) -> list[str]:
    """Follow the steps through the message definitions; returns the filter values used
    (and appends the last field's type to `leaf`: a message type, or a primitive's name).

    Raises:
        AssertionError: a field that the type does not have.
    """
    store = ma.rosbags_types().typestore
    filters = []
    current: str | None = msgtype
    kind, detail = None, None
    for name, filt in steps:
        assert current is not None, f'{name}: the path goes past a primitive field'
        fields = dict(store.fielddefs[current][1])
        assert name in fields, f'{current} has no field {name!r}'
        kind, detail = fields[name]
        if kind.name in ('SEQUENCE', 'ARRAY'):
            kind, detail = detail[0]
        current = detail if kind.name == 'NAME' else None
        if filt is not None:
            assert current is not None and filt[0] in dict(store.fielddefs[current][1])
            filters.append(filt[1])
    if leaf is not None:
        leaf.append(current if current is not None else detail[0])
    return filters


def diagnostics_keys() -> set[str]:
    """Keys the node publishes in its diagnostics status (ball and fluid scenes): the
    simulator's measures (outputs.diagnostic_values) plus the node's `extra` dict."""
    tree = ast.parse(Path(node.__file__).read_text('utf8'))
    extra = set()
    for stmt in ast.walk(tree):
        if (isinstance(stmt, ast.Assign) and isinstance(stmt.value, ast.Dict)
                and any(isinstance(t, ast.Name) and t.id == 'extra' for t in stmt.targets)):
            extra |= {k.value for k in stmt.value.keys if isinstance(k, ast.Constant)}
    assert {'step_ms', 'real_time_factor'} <= extra
    keys = set(extra)
    for scene in ('cube_drop', 'dam_break'):
        keys |= {k for k, _ in outputs.diagnostic_values(Simulator(scene=scene), {})}
    return keys


def test_foxglove_3d_panel_and_plots_name_published_topics(foxglove):
    """The 3D panel shows the node's topics (cloud coloured by the packed rgb field); every
    plot path is a real field path of a published topic and a key the node publishes."""
    panels = foxglove['configById']
    three_d = [v for k, v in panels.items() if k.startswith('3D!')]
    assert len(three_d) == 1
    topics = three_d[0]['topics']
    assert {'/particles', '/tank/markers', '/particles/markers'} <= set(topics)
    for name in topics:
        published(name)
    assert topics['/particles']['colorField'] == 'rgb'
    assert topics['/particles']['colorMode'] == 'rgb'  # "BGR (packed)": 0x00RRGGBB
    assert topics['/tank/markers']['visible'] and not topics['/particles/markers']['visible']
    assert three_d[0]['followTf'] == 'world'

    plots = {k: v for k, v in panels.items() if k.startswith('Plot!')}
    assert plots
    keys = diagnostics_keys()
    plotted, paths = set(), set()
    for config in plots.values():
        for p in config['paths']:
            topic, steps = _path_steps(p['value'])
            msgtype, _ = published(topic)
            leaf: list[str] = []
            filters = _walk_fields(msgtype, steps, leaf)
            if topic == '/diagnostics':
                assert filters and set(filters) <= keys, p['value']
                plotted |= set(filters)
            else:  # a number straight from a message field
                assert not filters and leaf == ['float64'], (p['value'], leaf)
                paths.add(p['value'])
    assert {'kinetic_energy', 'density_error_mean', 'step_ms', 'particles'} <= plotted
    assert {f'/tank/wrench.wrench.force.{a}' for a in 'xyz'} <= paths
    assert {f'/tank/gauges.data[{i}]' for i in range(3)} <= paths
    # every panel id used by the layout tree is configured
    ids = re.findall(r'"([A-Za-z0-9]+![\w-]+)"', json.dumps(foxglove['layout']))
    assert ids and set(ids) <= set(panels)


def test_views_are_installed_with_the_package():
    """setup.py installs config/* into share/water_tank_sim/config."""
    setup = (ROOT / 'setup.py').read_text('utf8')
    assert "(f'share/{PACKAGE}/config', glob('config/*'))" in setup
    assert RVIZ.is_file() and FOXGLOVE.is_file()


def test_ball_cloud_columns_in_one_pass_match_the_adapters():
    """The balls' speed and colour columns (one Numba pass) are msg_adapters' colormap and
    pack_rgb of |v|, exactly, at the range's ends, beyond them, for NaN and for 0."""
    from water_tank_sim import cloudcols

    rng = np.random.default_rng(3)
    vel = np.vstack([rng.normal(size=(2000, 3)), [[0, 0, 0], [2.0, 0, 0], [0, 0, -2.0],
                                                   [np.nan, 0, 0], [np.inf, 0, 0], [50, 0, 0]]])
    n = len(vel)
    for color_max in (2.0, 0.0, 1e-3):
        speed = np.empty(n, np.float32)
        rgb = np.empty(n, np.uint32)
        cloudcols.speed_colors(vel, n, 0.0, color_max, ma.COLORMAP_LEVELS,
                               ma.colormap_table(outputs.SPEED_MAP), speed, rgb)
        s = np.sqrt(vel[:, 0] * vel[:, 0] + vel[:, 1] * vel[:, 1] + vel[:, 2] * vel[:, 2])
        np.testing.assert_array_equal(speed, s.astype(np.float32))
        expect = ma.pack_rgb(ma.colormap(s, 0.0, color_max, outputs.SPEED_MAP), as_float=False)
        np.testing.assert_array_equal(rgb, expect)

    sim = Simulator(scene='cube_drop')
    sim.run(0.3)
    cols = outputs.particle_columns(sim, ('rgb', 'speed'), 'auto', 2.0)
    s = outputs.speeds(sim)
    np.testing.assert_allclose(cols['speed'], s.astype(np.float32), rtol=1e-6)
    assert cols['rgb'].dtype == np.uint32 and len(cols['rgb']) == sim.state.n
