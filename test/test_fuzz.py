"""Fuzz suite (issue 16): generated inputs of every type, thrown at the simulator directly and
at a running node over real DDS. Nothing may end the node or resim; every refusal is counted."""

from __future__ import annotations

import math
import os
import signal
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from fuzzgen import (COUNTS, big_floats, clouds, param_values, points, pose_stampeds,
                     quaternions, twists)
from geometry_msgs.msg import Point, Pose, PoseStamped, Quaternion, Twist
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.qos import QoSProfile, ReliabilityPolicy
from conftest import diag_values
from rosfixtures import NodeProcess, RosClient
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Header
from std_srvs.srv import Empty, SetBool, Trigger

import msg_adapters as ma
from water_tank_sim.bags.resim import apply_input, resim
from water_tank_sim.commands import pose_target
from water_tank_sim.config import SPECS, coerce
from water_tank_sim.errors import ConfigError, InputError
from water_tank_sim.node_params import NODE_SPECS
from water_tank_sim.simulator import SPAWN_MAX_SPEED, Simulator

os.environ.setdefault('ROS_PYTHON_CHECK_FIELDS', '1')

SLOW = os.environ.get('FUZZ_SLOW') == '1'  # set by the slow variants: 10x the examples


def _n(ci: int) -> int:
    return ci * 10 if SLOW else ci


def fuzz(n: int):
    """Deterministic in CI (derandomize: the same inputs every run), no per-input deadline."""
    return settings(max_examples=_n(n), deadline=None, derandomize=True, database=None,
                    suppress_health_check=list(HealthCheck))


REFUSED = (InputError, ma.InputError, ma.CloudError)


def _tally(kind: str, refused: bool) -> None:
    COUNTS[kind]['tried'] += 1
    COUNTS[kind]['refused' if refused else 'survived'] += 1


_SIM: dict[str, Simulator] = {}


def _sim() -> Simulator:
    """A small cube_drop (64 balls, capacity 600) shared by the direct tests, reset when full;
    at most 8 substeps a tick, so a ball spawned at SPAWN_MAX_SPEED costs no 64-substep ticks."""
    sim = _SIM.get('s')
    if sim is None or sim.state.n > 500:
        sim = _SIM['s'] = Simulator(scene='cube_drop', block=(4.0, 4.0, 4.0), max_particles=600,
                                    max_substeps=8)
    return sim


def _healthy(sim: Simulator) -> None:
    m = sim.metrics(overlap=False)
    assert m['finite'] and m['contained'], m
    assert math.isfinite(m['kinetic_energy'])


# ----------------------------------------------------------------- the simulator directly
@fuzz(300)
@given(quaternions())
@example(Quaternion(x=0.0, y=0.0, z=0.0, w=1e160))
@example(Quaternion(x=1.7e308, y=-1.7e308, z=1.7e308, w=1.7e308))
def test_quaternions_direct(msg):
    """Any Quaternion: refused (NaN, inf, zero) or a unit target the tank slews to."""
    sim = _sim()
    try:
        q, _ = ma.quaternion_from_msg(msg, 'tank/orientation')
    except REFUSED:
        _tally('Quaternion', True)
        return
    assert np.all(np.isfinite(q)) and abs(np.linalg.norm(q) - 1.0) < 1e-12
    apply_input(sim, 'orientation', msg)  # what resim does with the recorded message
    sim.step()
    _healthy(sim)
    _tally('Quaternion', False)


@fuzz(300)
@given(twists())
@example(Twist(angular=Twist().angular.__class__(x=0.0, y=0.0, z=1e200)))
@example(Twist(linear=Twist().linear.__class__(x=-1e200, y=0.0, z=0.0)))
def test_twists_direct(msg):
    """Any Twist: refused, or clamped to the limits in the commanded direction."""
    sim = _sim()
    try:
        lin, ang = ma.twist_from_msg(msg, 'tank/cmd_vel')
    except REFUSED:
        _tally('Twist', True)
        return
    sim.driver.reset()
    sim.driver.set_cmd_vel(lin, ang, sim.time)
    sim.driver.update(sim.time, sim.dt, 2.0, 2.0, 1.0, 1e9)
    omega, vel = sim.tank.omega, sim.tank.velocity
    for cmd, got in ((ang, omega), (lin, vel)):
        assert np.all(np.isfinite(got)) and np.linalg.norm(got) <= 2.0 * (1 + 1e-12)
        scale = np.max(np.abs(cmd))
        if scale > 2.0:  # clamped: the full limit, along the command
            u = cmd / scale
            assert np.linalg.norm(got) == pytest.approx(2.0, rel=1e-9)
            assert np.allclose(got / 2.0, u / np.linalg.norm(u), atol=1e-9)
    sim.driver.reset()
    sim.tank.reset_pose()
    _tally('Twist', False)


def _pose_sim() -> Simulator:
    """A small cube_drop of its own for the pose commands (its tank moves, up to max_travel
    0.5 m from home, which the other direct tests' shared tank must not)."""
    sim = _SIM.get('pose')
    if sim is None:
        sim = _SIM['pose'] = Simulator(scene='cube_drop', block=(4.0, 4.0, 4.0),
                                       max_particles=600, max_substeps=8)
    return sim


def _received(msg: PoseStamped) -> PoseStamped:
    """The message as a DDS subscriber gets it: rosidl strings end at the first NUL."""
    return PoseStamped(header=Header(stamp=msg.header.stamp,
                                     frame_id=msg.header.frame_id.split('\x00', 1)[0]),
                       pose=msg.pose)


@fuzz(300)
@given(pose_stampeds())
@example(PoseStamped(header=Header(frame_id='world')))  # upright at home
def test_pose_cmds_direct(msg):
    """Any PoseStamped: refused (another frame, NaN, inf, a zero quaternion, beyond
    max_travel) by the node's rule, or a target within max_travel that the tank moves to."""
    sim = _pose_sim()
    try:
        pos, q, _ = pose_target(msg, 'world', sim.driver, sim.cfg.max_travel)
    except REFUSED:
        _tally('PoseStamped', True)
        return
    assert np.linalg.norm(pos - sim.driver.home) <= sim.cfg.max_travel
    assert np.all(np.isfinite(q)) and abs(np.linalg.norm(q) - 1.0) < 1e-12
    apply_input(sim, 'pose_cmd', msg)  # what resim does with the recorded message
    assert np.array_equal(sim.driver.pose.position, pos)
    sim.step()
    _healthy(sim)
    assert np.linalg.norm(sim.tank.position - sim.driver.home) <= sim.cfg.max_travel + 1e-12
    _tally('PoseStamped', False)


_vel_elems = big_floats(allow_nan=False)


@fuzz(250)
@given(st.integers(1, 6).flatmap(lambda k: st.tuples(
    hnp.arrays(np.float64, (k, 3), elements=_vel_elems),
    hnp.arrays(np.float64, (k, 3), elements=_vel_elems),
    st.sampled_from((np.float32, np.float64)))))
@example((np.zeros((1, 3)), np.array([[1e25, 0.0, 0.0]]), np.float32))
@example((np.zeros((1, 3)), np.array([[3e38, -3e38, 3e38]]), np.float32))
@example((np.zeros((2, 3)), np.array([[1e300, 0.0, 0.0], [0.0, -1e300, 1e300]]), np.float64))
def test_spawn_extreme_finite_values_direct(data):
    """Finite positions and velocities of any size (as float32 or float64): speeds clamped to
    SPAWN_MAX_SPEED, points clipped inside; the next ticks stay finite and contained."""
    pos, vel, dtype = data
    with np.errstate(over='ignore'):
        pos = pos.astype(dtype).astype(np.float64)
        vel = vel.astype(dtype).astype(np.float64)
    sim = _sim()
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel))):  # float32 overflow: inf
        with pytest.raises(InputError):
            sim.spawn(pos, vel)
        _tally('spawn velocities', True)
        return
    sim.spawn(pos, vel)
    assert float(np.max(np.linalg.norm(sim.state.vel[:sim.state.n], axis=1))) <= (
        SPAWN_MAX_SPEED * (1 + 1e-9) + 1e-9)
    sim.step()
    _healthy(sim)
    _tally('spawn velocities', False)


@fuzz(300)
@given(clouds())
def test_clouds_direct(msg):
    """Any PointCloud2 on spawn_cloud, as resim applies it: refused with a CloudError or
    InputError, or spawned; the simulator steps on."""
    sim = _sim()
    try:
        apply_input(sim, 'spawn_cloud', msg)
    except REFUSED:
        _tally('PointCloud2', True)
        return
    sim.step()
    _healthy(sim)
    _tally('PointCloud2', False)


@fuzz(200)
@given(points())
def test_points_direct(msg):
    """Any spawn Point: refused (NaN/inf) or the block lands inside the tank."""
    sim = _sim()
    try:
        apply_input(sim, 'spawn', msg)
    except REFUSED:
        _tally('Point', True)
        return
    sim.step()
    _healthy(sim)
    _tally('Point', False)


_ALL_SPECS = SPECS + NODE_SPECS


@fuzz(400)
@given(st.sampled_from(_ALL_SPECS).flatmap(lambda s: st.tuples(st.just(s),
                                                                param_values(s.kind))))
def test_parameter_values_direct(item):
    """config.coerce (the node's check) refuses out-of-range or mistyped values with the
    key's name, and accepts only values inside the spec's range."""
    spec, value = item
    try:
        out = coerce(spec, value)
    except ConfigError as exc:
        assert spec.name in str(exc)
        _tally('parameter values', True)
        return
    nums = out if isinstance(out, tuple) else (out,) if isinstance(out, (int, float)) else ()
    for x in nums:
        assert math.isfinite(x)
        assert spec.lo is None or x >= spec.lo
        assert spec.hi is None or x <= spec.hi
    _tally('parameter values', False)


def test_diagnostics_max_overlap_is_the_real_measure():
    """Diagnostics' max_overlap (from the solver's pair list) equals the full search's, and is
    not 0 while a block lands (it was never computed)."""
    from water_tank_sim import outputs
    sim = Simulator(scene='cube_drop')
    sim.run(0.6)
    value = float(dict(outputs.diagnostic_values(sim, {}))['max_overlap'])
    assert value > 0.0
    assert value == pytest.approx(sim.metrics()['max_overlap'], rel=1e-5)


# ----------------------------------------------------------------- a running node
class _Node:
    """One node (recording) and one client for the module's node tests."""

    def __init__(self, tmp, **params) -> None:
        from conftest import next_domain
        self.domain = next_domain()
        self.bag = tmp / 'fuzz_bag'
        self.proc = NodeProcess(self.domain, {'record': str(self.bag), **params},
                                log_path=tmp / 'node.log')
        self.ros = RosClient(self.domain, 'fuzz_client')
        self.clouds = self.ros.subscribe('particles', PointCloud2)
        self.diags = self.ros.subscribe('diagnostics', DiagnosticArray)
        self.ros.wait_for(lambda: self.clouds and self.diags, 60, 'clouds and diagnostics')

    def rejected(self) -> dict[str, int]:
        return {k[len('rejected_'):]: int(v) for k, v in diag_values(self.diags).items()
                if k.startswith('rejected_')}

    def fresh_diag(self) -> dict[str, str]:
        n = len(self.diags)
        self.ros.wait_for(lambda: len(self.diags) > n, 10, 'a new diagnostics message')
        return diag_values(self.diags)


NODE_PARAMS = dict(scene='cube_drop', block=[3.0, 3.0, 3.0], max_particles=300,
                   max_angular_speed=0.3, max_linear_speed=0.3, max_travel=0.05,
                   status_period=0.25)


@pytest.fixture(scope='module')
def node(tmp_path_factory):
    n = _Node(tmp_path_factory.mktemp('fuzznode'), **NODE_PARAMS)
    yield n
    n.ros.close()
    if n.proc.alive():
        n.proc.stop()


def _expected_refusal(msg) -> str | None:
    """The rejected_* kind the node must count for this message, or None (accepted)."""
    try:
        if isinstance(msg, PoseStamped):
            pose_target(_received(msg), 'world', _sim().driver, NODE_PARAMS['max_travel'])
        elif isinstance(msg, Quaternion):
            ma.quaternion_from_msg(msg)
        elif isinstance(msg, Twist):
            ma.twist_from_msg(msg)
        elif isinstance(msg, Point):
            ma.point_from_msg(msg)
        else:
            cols = ma.cloud_to_arrays(msg, required=('x', 'y', 'z'))
            if not all(np.all(np.isfinite(c)) for k, c in cols.items()
                       if k in ('x', 'y', 'z', 'vx', 'vy', 'vz')):
                return 'spawn_cloud'
    except REFUSED:
        return {Quaternion: 'orientation', Twist: 'cmd_vel', Point: 'spawn',
                PoseStamped: 'pose_cmd'}.get(type(msg), 'spawn_cloud')
    return None


def test_node_takes_generated_messages_and_counts_every_refusal(node):
    """Quaternion, Twist, PoseStamped, Point and PointCloud2 inputs: every refusal counted by
    kind, the node alive and publishing at (nearly) its rate throughout."""
    ros = node.ros
    pubs = {Quaternion: ros.publisher('tank/orientation', Quaternion, 100),
            Twist: ros.publisher('tank/cmd_vel', Twist, 100),
            PoseStamped: ros.publisher('tank/pose_cmd', PoseStamped, 100),
            Point: ros.publisher('spawn', Point, 100),
            PointCloud2: ros.publisher('spawn_cloud', PointCloud2, 100)}
    ros.wait_for(lambda: all(p.get_subscription_count() for p in pubs.values()), 20,
                 'node subscriptions')
    # Filled to max_particles first, so the rate before and during carries the same load.
    spawn = ros.node.create_client(Trigger, 'spawn_block')
    ros.wait_for(spawn.service_is_ready, 20, 'spawn_block')
    while int(node.fresh_diag()['particles']) < NODE_PARAMS['max_particles']:
        fut = spawn.call_async(Trigger.Request())
        ros.wait_for(fut.done, 20, 'spawn_block reply')
    # The rate from the node's own step count (the client misses clouds while it generates).
    t0, s0 = time.monotonic(), int(node.fresh_diag()['steps'])
    ros.spin(2.0)
    t1, s1 = time.monotonic(), int(node.fresh_diag()['steps'])
    base_rate = (s1 - s0) / (t1 - t0)
    before = node.rejected()
    expected: dict[str, int] = {}

    @fuzz(180)
    @given(st.one_of(quaternions(), twists(), pose_stampeds(), points(), clouds()))
    @example(Quaternion(x=0.0, y=0.0, z=0.0, w=1e160))
    @example(PoseStamped(header=Header(frame_id='')))  # no frame: refused
    @example(PoseStamped(header=Header(frame_id='world'), pose=Pose(position=Point(x=1e300))))
    @example(PoseStamped(header=Header(frame_id='world\x00map')))  # DDS delivers 'world'
    def send(msg):
        kind = _expected_refusal(msg)
        if kind:
            expected[kind] = expected.get(kind, 0) + 1
        pubs[type(msg)].publish(msg)
        _tally(f'node: {type(msg).__name__}', kind is not None)
        ros.spin(0.01)

    send()
    rate = (int(node.fresh_diag()['steps']) - s1) / (time.monotonic() - t1)
    total = sum(before.get(k, 0) + v for k, v in expected.items())
    ros.wait_for(lambda: sum(node.rejected().get(k, 0) for k in expected) >= total, 20,
                 f'{total} refusals counted')
    ros.spin(0.6)
    after = node.rejected()
    for kind, n in expected.items():
        assert after[kind] - before.get(kind, 0) == n, (kind, after, before, expected)
    assert node.proc.alive()
    print(f'node rate: {base_rate:.1f} steps/s before, {rate:.1f} during the fuzz')
    # The generating client shares the 2 cores and the commanded motion makes the balls slosh
    # (more contact work per tick): a bound for "no stall", not a speed claim.
    assert rate >= 0.3 * base_rate, (rate, base_rate)
    diag = diag_values(node.diags)
    assert diag['finite'] == 'true' and diag['contained'] == 'true'


def _param_msg(name: str, value) -> ParameterMsg:
    v = ParameterValue()
    if isinstance(value, bool):
        v.type, v.bool_value = ParameterType.PARAMETER_BOOL, value
    elif isinstance(value, int):
        v.type, v.integer_value = ParameterType.PARAMETER_INTEGER, value
    elif isinstance(value, float):
        v.type, v.double_value = ParameterType.PARAMETER_DOUBLE, value
    elif isinstance(value, str):
        v.type, v.string_value = ParameterType.PARAMETER_STRING, value
    elif value and isinstance(value[0], bool):
        v.type, v.bool_array_value = ParameterType.PARAMETER_BOOL_ARRAY, list(value)
    elif value and isinstance(value[0], int):
        v.type, v.integer_array_value = ParameterType.PARAMETER_INTEGER_ARRAY, list(value)
    elif value and isinstance(value[0], str):
        v.type, v.string_array_value = ParameterType.PARAMETER_STRING_ARRAY, list(value)
    else:
        v.type, v.double_array_value = ParameterType.PARAMETER_DOUBLE_ARRAY, [
            float(x) for x in value]
    return ParameterMsg(name=name, value=v)


# Keys whose valid values could make the node heavy (capacity, rate, sizes): only refused
# values of these are sent; `record` has its own test.
_COSTLY = {'max_particles', 'rate_hz', 'substeps', 'max_substeps', 'radius', 'tank_size',
           'block', 'iterations', 'pbf_iterations', 'scene', 'record', 'emit_max', 'density',
           'smoothing_ratio', 'gravity', 'status_period', 'fluid_stiffness', 'cfl'}


def _valid(spec, value) -> bool:
    try:
        coerce(spec, value)
        return True
    except ConfigError:
        return False


def test_node_refuses_bad_parameters_counted_and_logged(node):
    """Every refused SetParameters value (mistyped, out of range, non-finite) is counted in
    rejected_parameter and logged, including those rclpy's own checks used to refuse."""
    ros = node.ros
    cli = ros.node.create_client(SetParameters, '/water_tank_sim/set_parameters')
    ros.wait_for(cli.service_is_ready, 20, 'set_parameters')
    before = node.rejected().get('parameter', 0)
    refused = 0

    @fuzz(120)
    @given(st.sampled_from(_ALL_SPECS).flatmap(
        lambda s: st.tuples(st.just(s), param_values(s.kind))).filter(
        lambda it: not (it[0].name in _COSTLY and _valid(*it))))
    @example((next(s for s in SPECS if s.name == 'rate_hz'), 1e9))  # rclpy's range refused it
    @example((next(s for s in SPECS if s.name == 'friction'), 'high'))  # and its type check
    def send(item):
        nonlocal refused
        spec, value = item
        fut = cli.call_async(SetParameters.Request(parameters=[_param_msg(spec.name, value)]))
        ros.wait_for(fut.done, 20, 'set_parameters reply')
        ok = fut.result().results[0].successful
        assert ok == _valid(spec, value) or spec.name == 'cloud_fields', (spec.name, value)
        refused += not ok
        _tally('node: parameters', not ok)

    send()
    ros.wait_for(lambda: node.rejected().get('parameter', 0) - before >= refused, 20,
                 f'{refused} parameter refusals counted')
    assert node.rejected()['parameter'] - before == refused
    assert 'parameter refused:' in node.proc.log()
    assert node.proc.alive()


def test_node_answers_every_request_of_a_burst(node):
    """50 calls at once per service are all answered; steps still queued at unpause are
    dropped; the real-time factor after reset is not negative."""
    ros = node.ros
    # The client's own response queue must hold a burst too (rclpy's default keeps 10): the
    # node answers a whole burst at one tick.
    deep = QoSProfile(depth=400, reliability=ReliabilityPolicy.RELIABLE)
    clients = {n: ros.node.create_client(t, n, qos_profile=deep) for n, t in
               (('pause', SetBool), ('step', Trigger), ('spawn_block', Trigger),
                ('reset', Empty))}
    for c in clients.values():
        ros.wait_for(c.service_is_ready, 20, 'services')

    def burst(name, req, k=50):
        futs = [clients[name].call_async(req) for _ in range(k)]
        ros.wait_for(lambda: all(f.done() for f in futs), 30, f'{k} replies of {name}')
        _tally('node: service calls', False)
        COUNTS['node: service calls']['tried'] += k - 1
        COUNTS['node: service calls']['survived'] += k - 1
        return [f.result() for f in futs]

    assert all(r.success for r in burst('pause', SetBool.Request(data=True)))
    ros.spin(0.3)
    burst('step', Trigger.Request(), 150)  # one a tick: most are still queued at the unpause
    clients['pause'].call_async(SetBool.Request(data=False))
    ros.spin(0.3)
    clients['pause'].call_async(SetBool.Request(data=True))
    ros.wait_for(lambda: diag_values(node.diags).get('paused') == 'true', 10, 'paused again')
    steps = int(diag_values(node.diags)['steps'])
    ros.spin(1.0)
    assert int(node.fresh_diag()['steps']) == steps, 'queued steps ran at the next pause'
    burst('pause', SetBool.Request(data=False))
    burst('spawn_block', Trigger.Request(), 20)
    burst('reset', Empty.Request())
    d = node.fresh_diag()
    assert not float(d['real_time_factor']) < 0.0, d['real_time_factor']  # nan: not yet known
    assert node.proc.alive()


def test_z_recording_made_meanwhile_resims_bit_identically(node):
    """The bag the node recorded through all of the above re-simulates bit-identically."""
    ros = node.ros
    n = len(node.clouds)
    ros.wait_for(lambda: len(node.clouds) > n + 5, 20, 'clouds still flowing')
    assert node.proc.stop(signal.SIGINT) == 0
    report = resim(node.bag)
    COUNTS['resim of the fuzzed run']['tried'] += 1
    COUNTS['resim of the fuzzed run']['survived'] += report.ok
    assert report.ok and report.complete and report.compared > 50, report.summary()


def test_record_at_run_time_and_a_bad_path_in_diagnostics(tmp_path, domain):
    """`record` set at run time starts (from t = 0) and stops a recording, an existing path is
    refused with its reason; a recording that cannot start shows as WARN with record_* keys."""
    (tmp_path / 'a_file').write_text('not a directory')
    bad = tmp_path / 'a_file' / 'bag'
    proc = NodeProcess(domain, dict(NODE_PARAMS, record=str(bad)), log_path=tmp_path / 'n.log')
    ros = RosClient(domain)
    try:
        diags = ros.subscribe('diagnostics', DiagnosticArray)
        ros.wait_for(lambda: diags, 60, 'diagnostics')
        st0 = diags[-1].status[0]
        d = diag_values(diags)
        assert st0.level == st0.WARN and d['record_recording'] == 'false', d
        assert d['record_error'] and 'not recording' in st0.message
        cli = ros.node.create_client(SetParameters, '/water_tank_sim/set_parameters')
        ros.wait_for(cli.service_is_ready, 20, 'set_parameters')

        def set_record(path) -> bool:
            fut = cli.call_async(SetParameters.Request(parameters=[_param_msg('record', path)]))
            ros.wait_for(fut.done, 20, 'reply')
            return fut.result().results[0].successful

        assert not set_record(str(tmp_path))  # exists: refused
        bag = tmp_path / 'live_bag'
        assert set_record(str(bag))
        ros.wait_for(lambda: diag_values(diags).get('record_recording') == 'true', 20, 'recording')
        assert not diags[-1].status[0].message.startswith('not recording')
        ros.spin(1.5)
        assert set_record('')
        ros.wait_for(lambda: 'record_recording' not in diag_values(diags), 20, 'recording stopped')
        report = resim(bag)
        assert report.ok and report.complete and report.compared > 10, report.summary()
        assert proc.alive()
    finally:
        ros.close()
        proc.stop()


def test_zz_fuzz_counts():
    """Print the counts (docs/reliability.md's table is made from this output)."""
    print('\nfuzz counts (kind: tried / refused / survived)')
    for kind, c in sorted(COUNTS.items()):
        print(f'  {kind}: {c["tried"]} / {c["refused"]} / {c["survived"]}')
    tried = sum(c['tried'] for c in COUNTS.values())
    print(f'  total: {tried}')


@pytest.mark.slow
def test_fuzz_slow():
    """The direct fuzz tests with 10x the examples (`pytest -m slow test/test_fuzz.py`)."""
    import subprocess
    import sys
    env = dict(os.environ, FUZZ_SLOW='1')
    r = subprocess.run([sys.executable, '-m', 'pytest', '-q', '-m', 'not slow', '-k', 'direct',
                        '-s', __file__], env=env)
    assert r.returncode == 0
