"""The tick publisher: what a sink asks for is built, in the node's order, and nothing else."""

import subprocess
import sys

import msg_adapters as ma
from water_tank_sim.node_params import parse_cloud_fields
from water_tank_sim.publish import Status, TickPublisher
from water_tank_sim.simulator import Simulator

OPTS = {'frame_id': 'world', 'publish_clock': True, 'color_mode': 'auto', 'color_max': 2.0}
FIELDS = parse_cloud_fields('rgb,speed')


class ListSink:
    """Wants the given keys; keeps what it is sent."""

    def __init__(self, keys):
        self.keys = set(keys)
        self.asked = []
        self.sent = []

    def wants(self, key):
        self.asked.append(key)
        return key in self.keys

    def send(self, key, msg):
        self.sent.append((key, msg))


def _tick(pub, sim, sink, stepped=True):
    types = pub.types
    header = pub.header('world', ma.time_from_sec(types, sim.time))
    pub.tick(sim, sink, OPTS, FIELDS, header, stepped)
    return [k for k, _ in sink.sent]


def test_publish_imports_no_ros():
    """Importing the publisher loads no rclpy (the backend is injected)."""
    code = 'import sys, water_tank_sim.publish; sys.exit("rclpy" in sys.modules)'
    assert subprocess.run([sys.executable, '-c', code], check=False).returncode == 0


def test_tick_sends_what_the_sink_wants_in_order():
    """Every wanted output once, in the node's order; the tank markers again only after the
    tank moved; /clock only after a step."""
    sim = Simulator(scene='cube_drop')
    sim.step()
    pub = TickPublisher(ma.rosbags_types(), 'test')
    everything = ('/clock', 'particles', 'particles/markers', 'tank/markers', 'tank/pose')
    sink = ListSink(everything)
    assert _tick(pub, sim, sink) == list(everything)
    sink.sent.clear()
    assert _tick(pub, sim, sink, stepped=False) == ['particles', 'particles/markers',
                                                    'tank/pose']
    sim.driver.set_target_orientation((0.0, 0.0, 0.3826834, 0.9238795))
    sim.step()
    sink.sent.clear()
    assert 'tank/markers' in _tick(pub, sim, sink)


def test_nothing_is_built_that_nobody_wants():
    """A sink that wants only the pose gets only the pose."""
    sim = Simulator(scene='cube_drop')
    pub = TickPublisher(ma.rosbags_types(), 'test')
    sink = ListSink({'tank/pose'})
    assert _tick(pub, sim, sink) == ['tank/pose']
    assert sink.sent[0][1].pose.orientation.w == 1.0


def test_diagnostics_level_from_the_judge():
    """The judge's level maps onto the backend's constants; an unwanted status is not built."""
    sim = Simulator(scene='cube_drop')
    pub = TickPublisher(ma.rosbags_types(), 'hw')
    header = pub.header('world', ma.time_from_sec(pub.types, 0.0))
    seen = {}

    def judge(values):
        seen.update(values)
        return Status('error', 'particles outside the tank')

    assert not pub.diagnostics(sim, ListSink(()), lambda: header, {}, judge)
    assert not seen
    sink = ListSink({'diagnostics'})
    assert pub.diagnostics(sim, sink, lambda: header, {'step_ms': 1.5}, judge)
    status = sink.sent[0][1].status[0]
    assert (status.level, status.message, status.hardware_id) == (
        2, 'particles outside the tank', 'hw')
    assert seen['step_ms'] == '1.5' and seen['contained'] == 'true'
