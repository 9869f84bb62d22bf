"""MuJoCo and PyBullet on our cube_drop ball scene (drop, settle, tilt), each in a subprocess."""

# The ball-scene peers of `water-tank bench perf --only balls_peers`. Each peer builds our
# cube_drop scene from the case this module writes (plain JSON) and runs in its own subprocess,
# so that a crash cannot take the benchmark down, its threads can be pinned (OMP_NUM_THREADS=1;
# both are single-threaded per step anyway) and its C-level prints (PyBullet's banner) stay off
# the protocol. The subprocesses stay alive between phases: perf.py runs phase by phase, ours
# then each peer, so that load on this shared machine hits every contender alike.
# What is the same: the box tank's inner size and centre (tank frame = the peers' world frame),
# the n sphere centres (our Simulator's lattice, spacing 2 r * 1.02, with its seeded jitter;
# n is what it spawns for a k-block: k = 20 gives 5,832 = 18^3, as 20 layers do not fit),
# radius r, density (so mass), gravity 9.81 m/s^2 along tank -z, friction mu 0.3 and restitution
# e 0.5 of every contact, the phases in sim time (falling, level, tilting 30 deg about x at
# 2 rad/s from rest, tilted), the 1/60 s tick at which phases end and states are sampled.
# What differs (printed with the rows, see DIFFERENCES):
#   - the tilt: ours turns the tank (TankDriver, slewing at max_angular_speed, arriving in whole
#     ticks); the peers keep their box still and turn gravity instead, g(t) = 9.81 (0, -sin a,
#     -cos a), a = min(30 deg, 2 rad/s (t - t_tilt)). Equal in the tank frame except the
#     fictitious forces of the turning tank (centrifugal up to w^2 R = 2 m/s^2 at the walls,
#     Coriolis, and the Euler kicks at its start and stop), which the peers do not see.
#   - walls: ours are analytic planes; the peers' are six static boxes WALL_HALF * 2 thick.
#   - time step: ours cfg.substeps per tick (more by its CFL rule); MuJoCo MJ_DT = 2 ms (its
#     default); PyBullet BULLET_DT = 1/240 s (its default).
#   - MuJoCo (its defaults unless said): integrator Euler, solver Newton (MuJoCo-CG: CG),
#     iterations 100, tolerance 1e-8, cone pyramidal, condim 3 (sliding friction only: no
#     torsional or rolling friction), impratio 1, solimp (0.9, 0.95, 1 mm), islands on, sleeping
#     off; solref (0.02 s, dampratio z) with z = -ln e / sqrt(pi^2 + ln^2 e) = 0.215 for e = 0.5
#     (its default dampratio 1 is a critically damped, non-bouncing contact); friction
#     (0.3, 0.005, 0.0001) on every geom (MuJoCo takes the max of the two: 0.3); <size
#     memory> MJ_MEMORY_PER_BALL bytes per ball (the arena it sizes itself could not be
#     allocated for 8,000 balls, and too small an arena drops constraints: its warnings, e.g.
#     CNSTRFULL, are reported in the row's note).
#   - PyBullet (its defaults unless said): DIRECT, one multibody per sphere (GEOM_SPHERE) made
#     with batchPositions, its sequential-impulse solver with 50 iterations, its ERP and
#     restitution velocity threshold, sleeping off, no rolling or spinning friction. Bullet
#     combines a pair's friction and restitution as the product of the two bodies' values:
#     every body gets sqrt(0.3) and sqrt(0.5), so every contact has 0.3 and 0.5.
#     One ball dropped 0.3 m onto the floor (2.3 m/s) rebounds with e 0.49 in MuJoCo (its
#     soft contact), 0.55 in PyBullet (its position correction adds a little).
#   - rolling resistance: ours cfg.rolling_friction (0.02) resists a rolling ball; the peers
#     have none (the pile spreads further and rolling balls on the tilted floor keep going).
#   - sleeping: ours skips the substeps of a still pile (cfg.sleep_speed); the peers never sleep.
#   - precision: all float64; the peers' broad phases are theirs (MuJoCo sweep and prune,
#     Bullet's dynamic AABB tree); ours the octree / cell grid.

from __future__ import annotations

import json
import math
import os
import select
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Protocol

import numpy as np

PEERS: dict[str, str] = {'MuJoCo': 'mujoco', 'MuJoCo-CG': 'mujoco', 'PyBullet': 'pybullet'}
DEFAULT_PEERS = ('MuJoCo', 'PyBullet')  # MuJoCo-CG on request (--ball-peers)
MJ_SOLVER = {'MuJoCo': 'Newton', 'MuJoCo-CG': 'CG'}
INSTALL = "pip install -e '.[peers]' (or .venv/bin/pip install mujoco pybullet)"
PHASES = ('falling', 'level', 'tilting', 'tilted')
MJ_DT = 0.002  # [s] MuJoCo's step (its default)
BULLET_DT = 1.0 / 240.0  # [s] PyBullet's step (its default)
WALL_HALF = 0.05  # [m] half thickness of the peers' wall boxes
MJ_MEMORY_PER_BALL = 400_000  # [bytes] MuJoCo's arena per ball (Newton used 2.3 GB on a
# touching 8,000-ball lattice: its Hessian's factor)
MJ_MEMORY_MIN = 256 * 2 ** 20  # [bytes]
TILT_DEG = 30.0  # [deg] about tank x
TILT_RATE = 2.0  # [rad/s] our cfg.max_angular_speed at its default
REST_WINDOW = 0.5  # [s] of sim time at the end over which the rest speeds are taken
DRIFT_WINDOW = 1.0  # [s] of sim time at the end over which the centre of mass drift is taken
SETUP_TIMEOUT = 600.0  # [s] wall time a peer may take to build its scene
GRACE = 60.0  # [s] beyond its cap before a silent peer is killed
EPS = 1e-9  # [s]
DIFFERENCES = (
    'Peers: the same centres, radius, density, mu 0.3, e 0.5, tank and phases; they turn gravity '
    '(not the box) 30 deg about x at 2 rad/s, so no fictitious forces; walls static boxes. '
    'MuJoCo: dt 2 ms, Euler, Newton (MuJoCo-CG: CG), pyramidal cone, condim 3, solref '
    '(0.02, 0.215) for e 0.5, other options its defaults. PyBullet: DIRECT, dt 1/240 s, 50 '
    'iterations, friction sqrt(0.3) and restitution sqrt(0.5) per body (Bullet multiplies '
    'them). Neither has rolling resistance (ours: rolling_friction, default 0.02) nor sleeping '
    '(ours does). Rate columns: '
    'sim s per wall s of the phase; rest speeds over the last 0.5 s, drift of the centre of '
    'mass over the last 1 s, tank frame.')


def schedule(end: float = 8.0, quick: bool = False, rate_hz: float = 60.0
             ) -> list[tuple[str, float, float]]:
    """The phases (name, start [s], end [s]) in sim time, each boundary on a 1/rate_hz tick.

    Falling 0 - 0.4 s, level to 3 s (1 s in quick), tilting for 30 deg at 2 rad/s rounded up
    to whole ticks (as our driver arrives), tilted up to ``end`` (at least 1 s after the tilt).
    """
    level_end = 1.0 if quick else 3.0
    tilt_end = level_end + math.ceil(math.radians(TILT_DEG) / TILT_RATE * rate_hz - EPS) / rate_hz
    end = max(end, tilt_end + DRIFT_WINDOW)
    end = math.ceil(end * rate_hz - EPS) / rate_hz
    return [('falling', 0.0, 0.4), ('level', 0.4, level_end), ('tilting', level_end, tilt_end),
            ('tilted', tilt_end, end)]


def ball_case(sim: Any, phases: list[tuple[str, float, float]], cap: float) -> dict[str, Any]:
    """The peers' description (plain JSON) of the cube_drop scene ``sim`` was built with.

    Args:
        sim: our Simulator of the cube_drop scene, before its first step.
        phases: schedule() of the run.
        cap: wall time [s] each contender may spend stepping, all phases together.

    Returns:
        n, radius [m], density [kg/m^3], friction, restitution, gravity [m/s^2], tank (3,)
        inner size [m], points (n, 3) sphere centres [m, tank frame], rate_hz, phases, the tilt
        (tilt_start [s], tilt_deg, tilt_rate [rad/s]) and cap [s].
    """
    cfg = sim.cfg
    n = sim.state.n
    pts = sim.tank.to_tank(sim.state.pos[:n])
    return {'n': int(n), 'radius': float(cfg.radius), 'density': float(cfg.density),
            'friction': float(cfg.friction), 'restitution': float(cfg.restitution),
            'gravity': float(cfg.gravity), 'tank': [float(s) for s in cfg.tank_size],
            'points': pts.tolist(), 'rate_hz': float(cfg.rate_hz),
            'phases': [list(p) for p in phases], 'tilt_start': phases[2][1],
            'tilt_deg': TILT_DEG, 'tilt_rate': float(cfg.max_angular_speed), 'cap': cap}


def tilt_angle(case: dict[str, Any], t: float) -> float:
    """The tank's tilt about x [rad] at sim time ``t`` [s]."""
    if t <= case['tilt_start']:
        return 0.0
    return min(math.radians(case['tilt_deg']), case['tilt_rate'] * (t - case['tilt_start']))


def tank_gravity(case: dict[str, Any], t: float) -> tuple[float, float, float]:
    """Gravity [m/s^2, tank frame] at sim time ``t``: world -z seen from the tilted tank."""
    a = tilt_angle(case, t)
    g = case['gravity']
    return (0.0, -g * math.sin(a), -g * math.cos(a))


def mj_dampratio(e: float) -> float:
    """MuJoCo's solref dampratio whose damped contact rebounds with restitution ``e``."""
    if e <= 0.0:
        return 1.0
    le = math.log(e)
    return -le / math.sqrt(math.pi ** 2 + le * le)


class Scene(Protocol):
    """What run_phase drives: ours or a peer."""

    steps: int

    @property
    def time(self) -> float: ...

    def advance(self, t_next: float, deadline: float) -> bool:
        """Step to sim time ``t_next`` [s]; False if wall clock ``deadline`` came first."""
        ...

    def sample(self) -> tuple[np.ndarray, np.ndarray]:
        """(n, 3) centres [m, tank frame] and (n, 3) velocities [m/s]."""
        ...


class OursScene:
    """Our Simulator behind the Scene protocol: the tank tilted by its driver at tilt_start."""

    def __init__(self, sim: Any, case: dict[str, Any]) -> None:
        self.sim = sim
        self.case = case
        self.steps = 0
        self._commanded = False
        half = math.radians(case['tilt_deg']) / 2.0
        self._target = np.array([math.sin(half), 0.0, 0.0, math.cos(half)])  # x, y, z, w

    @property
    def time(self) -> float:
        return float(self.sim.time)

    def advance(self, t_next: float, deadline: float) -> bool:
        sim = self.sim
        while sim.time < t_next - EPS:
            if not self._commanded and sim.time >= self.case['tilt_start'] - EPS:
                sim.driver.set_target_orientation(self._target)  # as tank/orientation does
                self._commanded = True
            sim.step()
            self.steps += sim.last_substeps
            if time.perf_counter() > deadline:
                return sim.time >= t_next - EPS
        return True

    def sample(self) -> tuple[np.ndarray, np.ndarray]:
        n = self.sim.state.n
        pos = self.sim.tank.to_tank(self.sim.state.pos[:n])
        vel = self.sim.state.vel[:n] - self.sim.tank.vel_to_world(
            np.zeros((n, 3)), self.sim.state.pos[:n])  # relative to the (moving) walls
        return pos, vel @ self.sim.tank.rotation()


def warm_up() -> None:
    """Compile / load our Numba kernels on a throwaway 8-ball tilt (not timed)."""
    from water_tank_sim.simulator import Simulator

    sim = Simulator(scene='cube_drop', block=(2, 2, 2))
    sim.threads = 1
    case = {'tilt_start': 1.0 / sim.cfg.rate_hz, 'tilt_deg': TILT_DEG}
    OursScene(sim, case).advance(4.0 / sim.cfg.rate_hz, math.inf)


class MuJoCoScene:
    """The case in MuJoCo: spheres as free bodies, the walls as boxes of the world body."""

    def __init__(self, case: dict[str, Any], solver: str = 'Newton') -> None:
        import mujoco

        self.mj = mujoco
        self.case = case
        self.steps = 0
        self.model = mujoco.MjModel.from_xml_string(mjcf(case, solver))
        self.data = mujoco.MjData(self.model)
        self._angle = 0.0

    @property
    def time(self) -> float:
        return float(self.data.time)

    def advance(self, t_next: float, deadline: float) -> bool:
        m, d, step = self.model, self.data, self.mj.mj_step
        dt = m.opt.timestep
        while d.time < t_next - EPS:
            a = tilt_angle(self.case, d.time + dt / 2)
            if a != self._angle:
                m.opt.gravity[:] = tank_gravity(self.case, d.time + dt / 2)
                self._angle = a
            step(m, d)
            self.steps += 1
            if time.perf_counter() > deadline:
                return d.time >= t_next - EPS
        return True

    def sample(self) -> tuple[np.ndarray, np.ndarray]:
        n = self.case['n']
        return (self.data.qpos.reshape(n, 7)[:, :3].copy(),
                self.data.qvel.reshape(n, 6)[:, :3].copy())  # free joint: linear part, world

    def warnings(self) -> str:
        """MuJoCo's warnings so far ('' if none), e.g. 'CNSTRFULL x3'."""
        out = []
        for name in dir(self.mj.mjtWarning):
            if name.startswith('mjWARN_'):
                k = int(getattr(self.mj.mjtWarning, name))
                if k < len(self.data.warning) and self.data.warning[k].number:
                    out.append(f'{name[7:]} x{self.data.warning[k].number}')
        return ', '.join(sorted(out))


def _walls(case: dict[str, Any]) -> list[tuple[tuple[float, float, float],
                                               tuple[float, float, float]]]:
    """The six wall boxes (half extents [m], centre [m]) around the inner box, overlapping at
    the edges."""
    hx, hy, hz = (s / 2.0 for s in case['tank'])
    w = WALL_HALF
    return [((hx + 2 * w, hy + 2 * w, w), (0.0, 0.0, -hz - w)),
            ((hx + 2 * w, hy + 2 * w, w), (0.0, 0.0, hz + w)),
            ((w, hy + 2 * w, hz + 2 * w), (-hx - w, 0.0, 0.0)),
            ((w, hy + 2 * w, hz + 2 * w), (hx + w, 0.0, 0.0)),
            ((hx + 2 * w, w, hz + 2 * w), (0.0, -hy - w, 0.0)),
            ((hx + 2 * w, w, hz + 2 * w), (0.0, hy + w, 0.0))]


def mjcf(case: dict[str, Any], solver: str = 'Newton') -> str:
    """The MJCF of ``case``: MuJoCo's defaults but for dt, solver, friction, solref, memory."""
    r = case['radius']
    memory = max(MJ_MEMORY_MIN, MJ_MEMORY_PER_BALL * case['n']) // 2 ** 20
    z = mj_dampratio(case['restitution'])
    mu = case['friction']
    gx, gy, gz = tank_gravity(case, 0.0)
    walls = ''.join(f'<geom type="box" size="{a:.9g} {b:.9g} {c:.9g}" '
                    f'pos="{x:.9g} {y:.9g} {zz:.9g}"/>'
                    for (a, b, c), (x, y, zz) in _walls(case))
    bodies = ''.join(f'<body pos="{x:.12g} {y:.12g} {zz:.12g}"><freejoint/>'
                     f'<geom type="sphere" size="{r:.9g}" density="{case["density"]:.9g}"/>'
                     '</body>' for x, y, zz in case['points'])
    return (f'<mujoco model="cube_drop"><option timestep="{MJ_DT:g}" '
            f'gravity="{gx:g} {gy:g} {gz:g}" solver="{solver}"/>'
            f'<size memory="{memory}M"/>'
            f'<default><geom condim="3" friction="{mu:g} 0.005 0.0001" '
            f'solref="0.02 {z:.6g}"/></default>'
            f'<worldbody>{walls}{bodies}</worldbody></mujoco>')


class BulletScene:
    """The case in PyBullet (DIRECT): a multibody per sphere, the walls static boxes."""

    def __init__(self, case: dict[str, Any]) -> None:
        import pybullet as pb

        self.pb = pb
        self.case = case
        self.steps = 0
        self.client = pb.connect(pb.DIRECT)
        pb.setTimeStep(BULLET_DT, physicsClientId=self.client)
        pb.setGravity(*tank_gravity(case, 0.0), physicsClientId=self.client)
        mu = math.sqrt(case['friction'])  # Bullet multiplies the two bodies' values
        e = math.sqrt(case['restitution'])
        for half, centre in _walls(case):
            shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half,
                                            physicsClientId=self.client)
            wall = pb.createMultiBody(0.0, shape, basePosition=centre,
                                      physicsClientId=self.client)
            pb.changeDynamics(wall, -1, lateralFriction=mu, restitution=e,
                              physicsClientId=self.client)
        r = case['radius']
        mass = case['density'] * 4.0 / 3.0 * math.pi * r ** 3
        sphere = pb.createCollisionShape(pb.GEOM_SPHERE, radius=r, physicsClientId=self.client)
        ids = pb.createMultiBody(mass, sphere, basePosition=[0.0, 0.0, 0.0],
                                 batchPositions=case['points'], physicsClientId=self.client)
        self.ids = list(ids) if isinstance(ids, (list, tuple)) else [ids]
        if len(self.ids) != case['n']:
            msg = f'PyBullet made {len(self.ids)} bodies of {case["n"]}'
            raise RuntimeError(msg)
        for b in self.ids:
            pb.changeDynamics(b, -1, lateralFriction=mu, restitution=e,
                              physicsClientId=self.client)
        self._angle = 0.0
        self._t = 0.0

    @property
    def time(self) -> float:
        return self._t

    def advance(self, t_next: float, deadline: float) -> bool:
        pb, c = self.pb, self.client
        while self._t < t_next - EPS:
            a = tilt_angle(self.case, self._t + BULLET_DT / 2)
            if a != self._angle:
                pb.setGravity(*tank_gravity(self.case, self._t + BULLET_DT / 2),
                              physicsClientId=c)
                self._angle = a
            pb.stepSimulation(physicsClientId=c)
            self.steps += 1
            self._t = self.steps * BULLET_DT
            if time.perf_counter() > deadline:
                return self._t >= t_next - EPS
        return True

    def sample(self) -> tuple[np.ndarray, np.ndarray]:
        pb, c = self.pb, self.client
        pos = np.array([pb.getBasePositionAndOrientation(b, physicsClientId=c)[0]
                        for b in self.ids])
        vel = np.array([pb.getBaseVelocity(b, physicsClientId=c)[0] for b in self.ids])
        return pos, vel


class Record:
    """The samples the rest measures are taken from (over the end of the run)."""

    def __init__(self) -> None:
        self.speeds: list[np.ndarray] = []
        self.com: list[tuple[float, np.ndarray]] = []
        self.last_pos: np.ndarray | None = None


def run_phase(scene: Scene, case: dict[str, Any], index: int, deadline: float,
              rec: Record) -> dict[str, Any]:
    """Run phase ``index`` of the case tick by tick (1/rate_hz), timing only the stepping.

    Samples (untimed): every tick of the last REST_WINDOW the speeds, at the start and the end
    of the last DRIFT_WINDOW the centre of mass.

    Returns:
        phase, sim_s and wall_s stepped, sim_per_wall, reached_s (sim time at the end),
        stopped (True if the wall clock ``deadline`` came first).
    """
    name, start, end = case['phases'][index]
    t_end = case['phases'][-1][2]
    rate = case['rate_hz']
    t0 = scene.time
    wall = 0.0
    stopped = False
    k = int(round(start * rate))
    last = int(round(end * rate))
    while k < last:
        k += 1
        t_next = k / rate
        if scene.time >= t_next - EPS:
            continue
        if time.perf_counter() > deadline:
            stopped = True
            break
        w0 = time.perf_counter()
        ok = scene.advance(t_next, deadline)
        wall += time.perf_counter() - w0
        if not ok:
            stopped = True
            break
        resting = t_next >= t_end - REST_WINDOW - EPS
        if resting or (not rec.com and t_next >= t_end - DRIFT_WINDOW - EPS):
            pos, vel = scene.sample()
            rec.last_pos = pos
            if resting:
                rec.speeds.append(np.linalg.norm(vel, axis=1))
            if not rec.com or t_next >= t_end - EPS:
                rec.com.append((t_next, pos.mean(axis=0)))
    sim_s = scene.time - t0
    return {'phase': name, 'sim_s': sim_s, 'wall_s': wall,
            'sim_per_wall': sim_s / wall if wall > 0 else math.nan,
            'reached_s': scene.time, 'stopped': stopped}


def rest_measures(case: dict[str, Any], rec: Record) -> dict[str, Any]:
    """The rest speed and drift at the end (empty if the run did not reach its end).

    Returns:
        speed_p90 and speed_max [m/s] over every ball and tick of the last REST_WINDOW,
        com_drift_m [m] of the centre of mass over the last DRIFT_WINDOW, escaped: centres
        outside the inner box at the end.
    """
    if not rec.speeds or len(rec.com) < 2 or rec.last_pos is None:
        return {}
    sp = np.concatenate(rec.speeds)
    half = np.asarray(case['tank']) / 2.0
    out = np.any(np.abs(rec.last_pos) > half, axis=1) | ~np.all(np.isfinite(rec.last_pos),
                                                                 axis=1)
    return {'speed_p90': float(np.percentile(sp, 90)), 'speed_max': float(sp.max()),
            'com_drift_m': float(np.linalg.norm(rec.com[-1][1] - rec.com[0][1])),
            'escaped': int(out.sum())}


def unavailable(peer: str) -> str | None:
    """Why ``peer`` cannot run here (with how to fix it), or None if it can."""
    import importlib.util

    if peer not in PEERS:
        return f'unknown peer {peer!r} (of {", ".join(PEERS)})'
    if importlib.util.find_spec(PEERS[peer]) is None:
        return f'{PEERS[peer]} not installed: {INSTALL}'
    return None


def peer_version(peer: str) -> str:
    """The peer's package version, e.g. 'mujoco 3.2.7' ('' if unknown)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return f'{PEERS[peer]} {version(PEERS[peer])}'
    except (PackageNotFoundError, KeyError):
        return ''


def _worker(peer: str, case_path: str) -> int:
    """Subprocess side: build, then one JSON line per command ('phase i', 'end') on stdin."""
    proto = os.fdopen(os.dup(1), 'w', buffering=1)
    os.dup2(2, 1)  # the engines' C prints (PyBullet's banner) go to stderr, not the protocol

    def send(msg: dict[str, Any]) -> None:
        proto.write(json.dumps(msg) + '\n')
        proto.flush()

    case = json.loads(Path(case_path).read_text())
    w0 = time.perf_counter()
    scene: MuJoCoScene | BulletScene
    if peer in MJ_SOLVER:
        scene = MuJoCoScene(case, MJ_SOLVER[peer])
        dt = MJ_DT
    else:
        scene = BulletScene(case)
        dt = BULLET_DT
    send({'ready': True, 'setup_s': time.perf_counter() - w0, 'n': case['n'], 'dt_s': dt})
    rec = Record()
    used = 0.0
    for line in sys.stdin:
        cmd = line.split()
        if not cmd:
            continue
        if cmd[0] == 'phase':
            res = run_phase(scene, case, int(cmd[1]), time.perf_counter() + case['cap'] - used,
                            rec)
            used += res['wall_s']
            res['steps'] = scene.steps
            if isinstance(scene, MuJoCoScene):
                res['warnings'] = scene.warnings()
            send(res)
        elif cmd[0] == 'end':
            res = rest_measures(case, rec)
            res['steps'] = scene.steps
            send(res)
            return 0
    return 0


class PeerProcess:
    """One peer's worker subprocess, driven phase by phase; errors end up in ``error``."""

    def __init__(self, peer: str, case_path: str, cap: float) -> None:
        self.peer = peer
        self.cap = cap
        self.used = 0.0  # [s] wall time stepped so far
        self.error: str | None = None
        self.proc: subprocess.Popen | None = None
        self._err = tempfile.TemporaryFile()
        root = str(Path(__file__).resolve().parents[1])  # benchmarks/ is not installed
        env = dict(os.environ, OMP_NUM_THREADS='1', OPENBLAS_NUM_THREADS='1',
                   MKL_NUM_THREADS='1')
        env['PYTHONPATH'] = os.pathsep.join(filter(None, [root, env.get('PYTHONPATH')]))
        try:
            # cwd: the case's (temporary) folder, where MuJoCo writes its MUJOCO_LOG.TXT
            self.proc = subprocess.Popen([sys.executable, '-m', __name__, peer, case_path],
                                         env=env, cwd=str(Path(case_path).parent),
                                         stdin=subprocess.PIPE,
                                         stdout=subprocess.PIPE, stderr=self._err)
        except OSError as exc:
            self.error = f'{peer} did not start: {exc}'

    def _ask(self, line: str | None, timeout: float) -> dict[str, Any]:
        if self.error is not None or self.proc is None:
            return {'error': self.error}
        proc = self.proc
        try:
            if line is not None:
                assert proc.stdin is not None
                proc.stdin.write((line + '\n').encode())
                proc.stdin.flush()
            assert proc.stdout is not None
            ready, _, _ = select.select([proc.stdout], [], [], timeout)
            reply = proc.stdout.readline() if ready else None
        except (BrokenPipeError, OSError):
            reply = b''
        if reply is None:
            self.close()
            self.error = f'{self.peer} silent for {timeout:.0f} s: killed'
        elif not reply:
            code = proc.wait()
            self._err.seek(0)
            lines = [x.strip() for x in self._err.read().decode(errors='replace').splitlines()
                     if x.strip(' ^~\t')]  # not the traceback's carets
            tail = ' '.join(lines[-2:])
            self.error = f'{self.peer} exited {code}: {tail[-300:]}'
        else:
            return json.loads(reply)
        return {'error': self.error}

    def ready(self) -> dict[str, Any]:
        """Wait for the scene to be built: {'setup_s', 'n', 'dt_s'} or {'error'}."""
        return self._ask(None, SETUP_TIMEOUT)

    def phase(self, index: int) -> dict[str, Any]:
        """Run phase ``index`` (run_phase's result) or {'error'}."""
        res = self._ask(f'phase {index}', max(self.cap - self.used, 0.0) + GRACE)
        self.used += res.get('wall_s', 0.0)
        return res

    def end(self) -> dict[str, Any]:
        """The rest measures (rest_measures' result, empty if it stopped early)."""
        res = self._ask('end', GRACE)
        self.close()
        return res

    def close(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


if __name__ == '__main__':
    sys.exit(_worker(sys.argv[1], sys.argv[2]))
