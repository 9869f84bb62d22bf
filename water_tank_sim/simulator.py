"""The simulator: a state, a tank and the step pipeline its scene declares."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numba
import numpy as np

from . import balls, cellgrid, gauges, integrate, octree, permute, walls
from .config import Config, make_config
from .errors import ConfigError, InputError
from .fluids.models import FLUID_MODELS
from .fluids.context import FluidContext
from .scenes import SCENES
from .state import ParticleState
from .tank import DriveStatus, Tank, TankDriver, max_wall_speed
from .timing import StageTimer
from .wrench import Wrench, WrenchMeter, static_wrench

PACKING_LIMIT = 0.6  # a spawn stops when particles would fill more than this of the tank volume
# Spawned velocities are clamped to this speed [m/s] in their own direction: far above what a
# scene makes (a fall through the largest tank, 100 m, ends at 44 m/s), low enough that kinetic
# energy, CFL sums and one substep's drift stay finite numbers the grid and the walls can use.
SPAWN_MAX_SPEED = 1000.0
# Block sites with no room yet (the tank below them still full of a falling block) wait this
# long [s, sim time] for room; what is still waiting then is dropped and reported.
SPAWN_WAIT = 5.0
PENDING_EVERY = 6  # waiting sites look for room every this many ticks (a search of the tank)
# The free-site search of a spawn gives up beyond this many lattice candidates (a fine radius
# in a large tank): the sites then wait for room where they were asked for.
FREE_SITES_MAX = 2_000_000
# Below this many particles a parallel kernel costs more in thread hand-offs than it saves
# (docs/decisions.md, "House: numbers moved out of comments"), so small scenes run
# single-threaded. Results do not depend on the thread count.
PARALLEL_MIN = 20000
# Verlet-list margin as a fraction of the smallest radius: candidates within r_i + r_j + skin +
# margin are kept and reused until a particle has moved margin / 2.
VERLET_MARGIN = 0.5
PROJECTION_MAX_SWEEPS = 64
# A slow pair within the skin is a speculative contact if it could close its gap within the
# substep at its approach speed plus this many resting thresholds (2 g h each); the rest of the
# skin's pairs stay candidates (projected, re-classified every substep) but not constraints.
SPECULATIVE_SPEED = 2.0
# From this many balls the substeps work on copies of the particles gathered in cell order
# (re-ordered at a neighbour rebuild, see REORDER_EVERY, and scattered back to the state's rows
# after each tick): the sweeps then walk memory forwards instead of jumping between spawn-order
# rows. Smaller scenes fit in cache (the gather and scatter would cost more than they save)
# and keep working on the state itself (numbers: docs/decisions.md).
REORDER_MIN = 15_000
# Re-order at one neighbour rebuild in this many: a landing block rebuilds every substep, and
# the order decays far slower than that (a re-order of 1M costs ~150 ms, a third of a rebuild).
REORDER_EVERY = 4


@dataclass
class SpawnResult:
    """What a spawn request did."""

    requested: int
    added: int
    dropped_capacity: int = 0
    dropped_full: int = 0
    dropped_occupied: int = 0
    clipped: int = 0
    clamped_speed: int = 0
    relocated: int = 0  # block sites that were taken, placed at the nearest free room instead
    pending: int = 0  # block sites waiting for room (delivered by later ticks)
    refused: str = ''  # why nothing at all was spawned (too big for the capacity or the tank)

    @property
    def dropped(self) -> int:
        return (self.dropped_capacity + self.dropped_full + self.dropped_occupied
                + (self.requested if self.refused else 0))

    def message(self) -> str | None:
        """A warning for the user, or None when everything was spawned where asked."""
        if self.refused:
            return f'spawn: {self.requested} refused: {self.refused}'
        parts = []
        if self.pending:
            parts.append(f'{self.pending} more as room appears in the tank (within '
                         f'{SPAWN_WAIT:g} s)')
        if self.dropped_capacity:
            parts.append(f'{self.dropped_capacity} dropped: max_particles reached')
        if self.dropped_full:
            parts.append(f'{self.dropped_full} dropped: the tank is full '
                         f'(packing limit {PACKING_LIMIT:g})')
        if self.dropped_occupied:
            parts.append(f'{self.dropped_occupied} dropped: no room for them in the tank')
        if self.clipped:
            parts.append(f'{self.clipped} clipped to the tank interior')
        if self.relocated:
            parts.append(f'{self.relocated} placed in the nearest free room (their place was '
                         f'taken)')
        if self.clamped_speed:
            parts.append(f'{self.clamped_speed} velocities clamped to {SPAWN_MAX_SPEED:g} m/s')
        if not parts:
            return None
        return f'spawn: {self.added} of {self.requested} added; ' + '; '.join(parts)


class Simulator:
    """One simulation run. Headless; the ROS node and the CLI drive it the same way.

    Attributes:
        cfg: the frozen configuration.
        state: particles (world frame).
        tank: the tank and its pose; driver: its command handling.
        tick: ticks done; time: sim time [s] = tick / rate_hz.
        components: what runs, from the scene.
        stage_time: accumulated wall time per stage [s] (for benchmarks).
    """

    def __init__(self, cfg: Config | None = None, **values) -> None:
        self.timer = StageTimer()
        self._cfg = cfg if cfg is not None else make_config(values)
        self.scene = SCENES[self.cfg.scene]
        self.components = self.scene.components
        self.state = ParticleState(self.cfg.max_particles)
        self.tank = Tank.box(self.cfg.tank_size)
        self.driver = TankDriver(self.tank)
        self._fluid_ctx = FluidContext(self.state, self.tank, self.cfg, self.timer,
                                       gravity_on='gravity' in self.components)
        self._contact_state = _ContactArrays(self.cfg.max_particles, len(self.tank.offsets))
        self.substep_passes: list[Callable[[float], None]] = self._assemble()
        # Ball scenes with contacts come to rest; sleeping skips the substeps of a still pile.
        self._sleeps = self.fluid is None and 'contacts' in self.components
        self.check_stable(self.cfg)
        # Numba threads; None: 1 below PARALLEL_MIN (a fluid's parallel_min), else all
        self.threads: int | None = None
        self.last_drive = DriveStatus()
        self.last_substeps = self.cfg.substeps
        # The contents' wrench on the tank is measured only while someone wants it (the node
        # sets this from its subscribers and recording); `wrench` is then the last tick's.
        self.measure_wrench = False
        self.wrench: Wrench | None = None
        self._meter = WrenchMeter(ballistic=self.fluid is None)
        self._reset_run()

    @property
    def cfg(self) -> Config:
        """The frozen configuration of this run (a live change replaces it: set_live)."""
        return self._cfg

    @cfg.setter
    def cfg(self, cfg: Config) -> None:
        self._cfg = cfg
        self._fluid_ctx.cfg = cfg  # the fluid model sees the same config

    @property
    def stage_time(self) -> dict[str, float]:
        """Accumulated wall time per stage [s] since the last reset (self.timer's totals)."""
        return self.timer.totals

    # ----------------------------------------------------------------- assembly
    def _assemble(self) -> list[Callable[[float], None]]:
        """The substep passes of this scene, in order: only what it declares."""
        comps = set(self.components)
        self.fluid = None
        fluid_names = comps & set(FLUID_MODELS)
        if fluid_names:
            # A fluid model owns the whole substep (predict, solve, walls, velocity update).
            (name,) = fluid_names
            self.fluid = FLUID_MODELS[name](self._fluid_ctx)
            passes_f: list[Callable[[float], None]] = []
            if 'tank_motion' in comps:
                passes_f.append(self._pass_tank)
            passes_f.append(self.fluid.substep)
            return passes_f
        passes: list[Callable[[float], None]] = [self._pass_drift]
        if 'tank_motion' in comps:
            passes.append(self._pass_tank)
        if 'walls' in comps:
            passes.append(self._pass_walls)
        if 'contacts' in comps:
            passes.append(self._pass_contacts)
        elif 'walls' in comps:
            passes.append(self._pass_wall_solve)
        if 'walls' in comps:
            passes.append(self._pass_clamp)
        return passes

    def _reset_run(self) -> None:
        self.state.clear()
        self.tank.reset_pose()
        self.driver.reset()
        self.rng = np.random.default_rng(self.cfg.seed)
        self.tick = 0
        self.time = 0.0
        self.emitted = 0
        self._candidates = None
        self._order = None  # working slot -> state row while the solver works in cell order
        self._w = self.state
        self._clear_valid = False
        self._contact_moved = 0.0
        self._wall_speed = 0.0
        self._stamp = 0  # substeps of the contact solver (its warm start reads the last one's)
        self._asleep = False
        self._asleep_n = 0
        self._asleep_cfg: Config | None = None
        self._slow_time = 0.0  # how long every ball has been slower than cfg.sleep_speed [s]
        self.neighbour_builds = 0
        self._pending: _PendingSites | None = None
        self._delivered_at = -1  # the tick whose waiting sites were last looked at
        self.spawn_reports: list[SpawnResult] = []  # deliveries of pending sites, for the caller
        self.timer.clear()
        self.wrench = None
        if self.fluid is not None:
            self.fluid.reset()
        if self.scene.populate is not None:
            self.scene.populate(self)

    def reset(self, cfg: Config | None = None) -> None:
        """Back to t = 0 with the scene's initial particles (optionally with a new config)."""
        if cfg is not None and cfg != self.cfg:
            measure = self.measure_wrench
            self.__init__(cfg)
            self.measure_wrench = measure
            return
        self._reset_run()

    def set_live(self, cfg: Config) -> None:
        """Adopt a config that differs only in live keys (see config.SPECS).

        Raises:
            ConfigError: the model cannot be stable with it (the old config stays).
        """
        old, self.cfg = self.cfg, cfg
        try:
            self.check_stable(cfg)
        except ConfigError:
            self.cfg = old
            raise

    def check_stable(self, cfg: Config) -> None:
        """Refuse a configuration whose fluid model needs more substeps than allowed."""
        if self.fluid is None:
            return
        need = self.fluid.min_substeps(cfg.dt)
        if need > cfg.max_substeps:
            msg = (f'{cfg.scene}: fluid_stiffness={cfg.fluid_stiffness:g} at rate_hz='
                   f'{cfg.rate_hz:g} needs {need} substeps per tick to stay stable, but '
                   f'max_substeps={cfg.max_substeps}; raise max_substeps or lower the stiffness')
            raise ConfigError(msg)

    # ----------------------------------------------------------------- stepping
    @property
    def dt(self) -> float:
        """Tick period [s]."""
        return self.cfg.dt

    def substeps_for_tick(self) -> int:
        """Substeps of the next tick: at least cfg.substeps, more if the CFL rule asks.

        Balls (CFL on the radius): the fastest particle, plus the fastest wall point
        (|v| + |omega| R), moves at most ``cfl`` times the smallest radius per substep.
        Water (CFL on the smoothing length, FluidModel.max_substep): the same speed moves at
        most ``fluid_cfl`` times h per substep, and the model's own limits (clavet's sound
        speed: min_substeps) hold.
        """
        cfg = self.cfg
        n = self.state.n
        floor = cfg.substeps
        if self.fluid is not None:  # a fluid model may need more for stability (clavet)
            floor = max(floor, self.fluid.min_substeps(cfg.dt))
        if n == 0 or (cfg.cfl <= 0.0 if self.fluid is None else cfg.fluid_cfl <= 0.0):
            return int(min(floor, cfg.max_substeps))
        speed = integrate.max_speed(self.state.vel, n) + max_wall_speed(self.tank)
        speed += cfg.gravity * cfg.dt  # what gravity adds during the tick
        if self.fluid is not None:
            dt_max = self.fluid.max_substep(speed)
            ratio = cfg.dt / dt_max if dt_max > 0.0 else math.inf
        else:
            rmin = self.state.min_radius
            ratio = speed * cfg.dt / (cfg.cfl * rmin) if rmin > 0 else float(cfg.substeps)
        if not ratio < cfg.max_substeps:  # also inf or NaN: no int() of it
            return int(cfg.max_substeps)
        return int(min(max(floor, math.ceil(ratio)), cfg.max_substeps))

    def step(self) -> None:
        """Advance one tick (1 / rate_hz seconds) in substeps; dt never comes from the clock."""
        cfg = self.cfg
        least = PARALLEL_MIN if self.fluid is None else self.fluid.parallel_min
        threads = self.threads or (1 if self.state.n < least
                                   else numba.config.NUMBA_NUM_THREADS)
        if numba.get_num_threads() != threads:
            numba.set_num_threads(threads)
        if self.scene.on_tick is not None:
            self.scene.on_tick(self)  # scene events (commands at set times, fluid emitters)
        if 'tank_motion' in self.components:
            self.last_drive = self.driver.update(self.time, cfg.dt, cfg.max_angular_speed,
                                                 cfg.max_linear_speed, cfg.cmd_timeout,
                                                 cfg.max_travel, cfg.max_linear_accel,
                                                 cfg.max_angular_accel)
        if 'emitter' in self.components:
            self._emit()
        self.deliver_pending()
        if self._asleep and not self._wakes():
            self.tick += 1
            self.time = self.tick / cfg.rate_hz
            if self.measure_wrench:
                self.wrench = static_wrench(self.state, self.tank, self._g())
            return
        self._asleep = False
        start = self.state.pos[:self.state.n].copy() if self._sleeps else None
        nsub = self.substeps_for_tick()
        self.last_substeps = nsub
        h = cfg.dt / nsub
        # The tank's velocities are set once a tick (driver.update): so is its wall speed.
        self._wall_speed = max_wall_speed(self.tank)
        self._work_begin()
        meter = self._meter if self.measure_wrench else None
        if meter is None:
            self.wrench = None
            for _ in range(nsub):
                for p in self.substep_passes:
                    p(h)
        else:
            meter.begin(self._w)
            g = self._g()
            for _ in range(nsub):
                meter.before(self.tank)
                for p in self.substep_passes:
                    p(h)
                meter.after(self._w, self.tank, h, g)
            self.wrench = meter.end()
        self._work_end()
        self.tick += 1
        self.time = self.tick / cfg.rate_hz
        if start is not None:
            self._settle_check(start)

    # ----------------------------------------------------------------- sleeping
    @property
    def asleep(self) -> bool:
        """True while the balls sleep: every one moved slower than ``sleep_speed`` for
        ``sleep_time`` with the tank still, so ticks skip the substeps until something wakes
        them (see _wakes)."""
        return self._asleep

    def _settle_check(self, start: np.ndarray) -> None:
        """After an awake tick: count how long every ball has moved less than
        cfg.sleep_speed * dt a tick (``start``: positions at the tick's start), and put the
        tank's contents to sleep (velocities and spins exactly zero) once that lasts
        cfg.sleep_time with the tank at rest and no spawn waiting. The tank's contents are one
        island: a ball still moving anywhere keeps every ball awake.

        Displacement, not velocity: a ball jammed between a wall and the pile can keep a
        velocity of millimetres per second that the projection takes back every substep (it
        does not move), and it must not keep the pile awake for ever.
        """
        cfg, st = self.cfg, self.state
        if (cfg.sleep_speed <= 0.0 or st.n == 0 or self._pending is not None
                or np.any(self.tank.omega) or np.any(self.tank.velocity)
                or len(start) != st.n
                or integrate.max_displacement(st.pos, start, st.n) >= cfg.sleep_speed * cfg.dt):
            self._slow_time = 0.0
            return
        self._slow_time += cfg.dt
        if self._slow_time >= cfg.sleep_time - 1e-9:
            st.vel[:st.n] = 0.0
            st.omega[:st.n] = 0.0
            self._asleep = True
            self._asleep_n = st.n
            self._asleep_cfg = cfg
            self._slow_time = 0.0

    def _wakes(self) -> bool:
        """Whether sleeping balls must wake this tick: the tank moves, particles were added
        or are waiting to be, the configuration changed, or a ball was given a velocity."""
        st = self.state
        return bool(np.any(self.tank.omega) or np.any(self.tank.velocity)
                    or st.n != self._asleep_n or self._pending is not None
                    or self.cfg != self._asleep_cfg
                    or integrate.max_surface_speed(st.vel, st.omega, st.radius, st.n) > 0.0)

    def run(self, duration: float) -> None:
        """Step for ``duration`` simulated seconds (rounded to whole ticks)."""
        for _ in range(int(round(duration * self.cfg.rate_hz))):
            self.step()

    # ----------------------------------------------------------------- working order
    def _work_begin(self) -> None:
        """Point the ball passes at the particles: the state itself, or (REORDER_MIN balls and
        more) copies of its rows in the solver's cell order (``self._order``)."""
        st = self.state
        # Particles may have been added, moved or re-gathered since the last tick: no wall
        # clearance from it is used (see _pass_walls).
        self._clear_valid = False
        n = st.n
        if self.fluid is not None or 'contacts' not in self.components or n < REORDER_MIN:
            if self._order is not None:
                self._order = None
                self._candidates = None
            self._w = st
            return
        if self._order is None or len(self._order) != n:
            # First tick in working order, or particles were added (appended rows keep
            # their slots at the end until the rebuild this forces re-orders them).
            old = np.zeros(0, np.int64) if self._order is None else self._order
            self._order = np.concatenate([old, np.arange(len(old), n, dtype=np.int64)])
            self._candidates = None
        w = self._w
        if w is st or w.capacity < n:
            w = self._w = _Work(st.capacity)
        w.n, w.min_radius = n, st.min_radius
        permute.gather_rows(self._order, n, _spheres(st), _spheres(w))

    def _work_end(self) -> None:
        """Scatter the working copies' positions, velocities and spins back to the state's
        rows."""
        if self._w is self.state:
            return
        w = self._w
        permute.scatter_rows(self._order, self.state.n, _spheres(w), _spheres(self.state))

    def _reorder(self, cell: float) -> np.ndarray:
        """Re-gather the working copies (and the per-particle wall scratch) in cell order.

        Returns:
            (n,) int64: the new working row of each old one.
        """
        w, n, cs = self._w, self._w.n, self._contact_state
        q = cellgrid.spatial_order(w.pos[:n], cell)
        for a in (w.pos, w.vel, w.omega, w.radius, w.inv_mass, cs.wall_target, cs.wall_lam,
                  cs.wall_ft, cs.wall_fr, cs.near, cs.clear):
            a[:n] = a[q]
        self._order = self._order[q]
        moved_to = np.empty(n, np.int64)
        moved_to[q] = np.arange(n)
        return moved_to

    def _gz(self) -> float:
        return -self.cfg.gravity if 'gravity' in self.components else 0.0

    def _g(self) -> np.ndarray:
        """Gravity [m/s^2, world] as the passes apply it."""
        return np.array([0.0, 0.0, self._gz()])

    def _pass_drift(self, h: float) -> None:
        with self.timer('integrate'):
            integrate.kick_drift(self._w.pos, self._w.vel, self._w.n, self._gz(), h)

    def _pass_tank(self, h: float) -> None:
        self.tank.advance(h)

    def _v_rest(self, h: float) -> float:
        # Approach speeds below what gravity adds in two substeps are resting contacts, not
        # impacts: this is what keeps piles from jittering.
        return 2.0 * self.cfg.gravity * h + 1e-9

    def _skin(self) -> float:
        return 0.1 * self.state.min_radius

    def _pass_walls(self, h: float) -> None:
        with self.timer('walls'):
            st, tk, cs = self._w, self.tank, self._contact_state
            reach = math.inf  # the first substep of a tick tests every particle's planes
            if self._clear_valid:
                # How far a wall point can have moved (|v| + |omega| R) h in _pass_tank, plus
                # the drift's g h^2 / 2 (not in |v| h: v is the post-kick velocity); a margin
                # for round-off.
                reach = ((self._wall_speed * h + 0.5 * abs(self._gz()) * h * h) * (1 + 1e-6)
                         + 1e-12)
            params = walls.WallParams(self._gz(), self.cfg.restitution, self.cfg.friction,
                                      self._v_rest(h), self._skin(), h)
            walls.wall_contacts(st.pos, st.vel, st.omega, st.radius, st.n, tk.walls(), params,
                                cs.walls(), reach)
            self._contact_moved = 0.0  # what the contact passes move particles by (_pass_clamp)

    def _pass_wall_solve(self, h: float) -> None:
        with self.timer('walls'):
            st, tk, cs = self._w, self.tank, self._contact_state
            walls.solve_walls(st.pos, st.vel, st.omega, st.radius, st.n, tk.walls(),
                              self.cfg.friction, self.cfg.rolling_friction, cs.walls())

    def _pass_contacts(self, h: float) -> None:
        st, tk, cs, cfg = self._w, self.tank, self._contact_state, self.cfg
        n = st.n
        skin = self._skin()
        with self.timer('neighbours'):
            cand = self._candidates
            # Verlet list: candidates are searched with a margin and reused across substeps until
            # some pair's distance may have changed by that margin since the search (a falling
            # block keeps its list: its pairs' distances have not changed).
            if (cand is None or cand.n != n
                    or integrate.pair_drift_bound(st.pos, cand.pos_at_build, n) > cand.margin):
                margin = VERLET_MARGIN * st.min_radius
                old = cand if cand is not None and cand.n == n else None
                old_pi = old_pj = None
                if old is not None:
                    old_pi, old_pj = old.pi, old.pj
                if st is not self.state and (cand is None
                                             or self.neighbour_builds % REORDER_EVERY == 0):
                    moved_to = self._reorder(2.0 * st.min_radius + skin + margin)
                    if old is not None:  # the old pairs in the new row numbers
                        old_pi, old_pj = moved_to[old_pi], moved_to[old_pj]
                pi, pj = octree.pairs(st.pos, st.radius, n, extra=skin + margin, sort=False)
                if len(pi) and 'gravity' in self.components:
                    # Solve order: bottom-up along gravity, in layers of half a radius (stable:
                    # deterministic ties).
                    order = balls.height_order(st.pos, pi, pj, 0.5 * st.min_radius)
                    pi, pj = pi[order], pj[order]
                cand = self._candidates = _Candidates(pi, pj, st.pos[:n].copy(), margin, n)
                if old is not None:
                    balls.carry_accumulated(old_pi, old_pj, old.acc, self._stamp, pi, pj,
                                            cand.acc, n)
                if len(pi):  # the most pairs any particle is in (bounds its moves: _pass_clamp)
                    cand.most_pairs = int((np.bincount(pi, minlength=n)
                                           + np.bincount(pj, minlength=n)).max())
                self.neighbour_builds += 1
        with self.timer('contact_solve'):
            cand.ensure_scratch()
            spheres = _spheres(st)
            self._stamp += 1
            params = balls.ContactParams(cfg.restitution, cfg.friction, cfg.rolling_friction,
                                         self._v_rest(h), skin, h,
                                         SPECULATIVE_SPEED * self._v_rest(h), self._stamp)
            contacts = cand.contacts()
            m, shifted = balls.pair_contacts(spheres, cand.pi, cand.pj, params, contacts,
                                             cand.acc)
            touching = cs.touching[:walls.touching(cs.wall_target, cs.near, n, cs.touching)]
            tank = tk.walls()
            vel0 = cs.vel0[:n]
            vel0[:] = st.vel[:n]
            solve = balls.SolveParams(cfg.iterations, cfg.friction, cfg.rolling_friction,
                                      self._stamp, self._gz() != 0.0)
            balls.solve_contacts(m, spheres, solve, contacts, cand.acc, touching, tank,
                                 cs.walls())
            drifted = integrate.constraint_drift(st.pos, st.vel, vel0, n, h)
        with self.timer('projection'):
            # Sweep until the worst overlap is below 1 % of the smallest radius: deep stacks need
            # more sweeps than the velocity solve's iterations (bounded, so a tick always ends).
            # Over every candidate, not only this substep's contacts: the sweeps lift a stack
            # that an impact wave compressed, and a lifted ball can be pushed into a neighbour
            # that was not a contact (a fast pair not yet touching; 0.84 r overlaps in a landing
            # block before this).
            _, projected = balls.project_contacts(PROJECTION_MAX_SWEEPS, len(cand.pi), spheres,
                                                  cand.pi, cand.pj, touching, tank, 0.1 * skin,
                                                  self._gz() != 0.0)
            # No particle moved further than its pairs times the largest move per pair (the
            # touching ones also moved into the walls, but wall_contacts marked them unknown).
            self._contact_moved = ((cand.most_pairs * (shifted + projected) + drifted)
                                   * (1 + 1e-6) + 1e-12)

    def _pass_clamp(self, h: float) -> None:
        with self.timer('walls'):
            st, tk = self._w, self.tank
            walls.clamp_inside(st.pos, st.vel, st.radius, st.n, tk.walls(), 8,
                               self._contact_state.clear, self._contact_moved)
            self._clear_valid = True  # for the next substep's _pass_walls, within this tick

    # ----------------------------------------------------------------- spawning
    def _particle_volume(self, r: np.ndarray) -> np.ndarray:
        return (4.0 / 3.0) * math.pi * r ** 3

    def spawn(self, pos_tank: np.ndarray, vel_tank: np.ndarray | None = None,
              radius: float | None = None) -> SpawnResult:
        """Add particles given in the tank frame; velocities relative to the tank (tank frame).

        Points outside the tank are clipped to the interior; what does not fit (capacity, or a
        tank filled to the packing limit) is dropped. Raises InputError on non-finite input.
        """
        pos_tank = np.asarray(pos_tank, dtype=np.float64).reshape(-1, 3)
        k = len(pos_tank)
        if vel_tank is None:
            vel_tank = np.zeros((k, 3))
        vel_tank = np.asarray(vel_tank, dtype=np.float64).reshape(-1, 3)
        if len(vel_tank) != k:
            msg = f'spawn: {k} positions but {len(vel_tank)} velocities'
            raise InputError(msg)
        if not (np.all(np.isfinite(pos_tank)) and np.all(np.isfinite(vel_tank))):
            msg = 'spawn: positions and velocities must be finite'
            raise InputError(msg)
        vel_tank, clamped = clamp_speeds(vel_tank, SPAWN_MAX_SPEED)
        r = float(self.cfg.radius if radius is None else radius)
        result = SpawnResult(requested=k, added=0, clamped_speed=clamped)
        fit_cap = min(k, self.state.free)
        result.dropped_capacity = k - fit_cap
        used = float(self._particle_volume(self.state.radius[: self.state.n]).sum())
        room = PACKING_LIMIT * self.tank.volume() - used
        fit_vol = max(0, int(room // float(self._particle_volume(np.array(r)))))
        take = min(fit_cap, fit_vol)
        result.dropped_full = fit_cap - take
        if take == 0:
            return result
        pts, result.clipped = self.tank.clip_inside(pos_tank[:take], r)
        pos_w = self.tank.to_world(pts)
        vel_w = self.tank.vel_to_world(vel_tank[:take], pos_w)
        radii = np.full(take, r)
        mass = self.cfg.density * self._particle_volume(radii)
        result.added = self.state.add(pos_w, vel_w, radii, mass)
        return result

    def block_points(self, center_tank: np.ndarray | None = None) -> tuple[np.ndarray, bool]:
        """Lattice points of the scene's spawn block [m, tank frame], shifted to fit the tank.

        Returns:
            (points (k, 3), shifted): shifted is True when the centre had to move inside.
        """
        cfg = self.cfg
        nx, ny, nz = (int(round(b)) for b in cfg.block)
        center = np.asarray(cfg.block_center if center_tank is None else center_tank,
                            dtype=np.float64)
        if not np.all(np.isfinite(center)):
            msg = 'spawn: block centre must be finite'
            raise InputError(msg)
        r = cfg.radius
        spacing = 2.0 * r * 1.02
        axes = [(np.arange(m) - (m - 1) / 2.0) * spacing for m in (nx, ny, nz)]
        gx, gy, gz = np.meshgrid(*axes, indexing='ij')
        lattice = np.stack([gx.ravel(), gy.ravel(), gz.ravel()], axis=1)
        # Shift the whole block inside the tank's bounding box (exact for the box tank), then
        # clip points individually (other convex shapes).
        lo = self.tank.vertices.min(axis=0) + r
        hi = self.tank.vertices.max(axis=0) - r
        half = np.array([a.max() if len(a) else 0.0 for a in axes])
        c = np.where(hi - lo >= 2 * half, np.clip(center, lo + half, hi - half), (lo + hi) / 2)
        shifted = bool(np.any(np.abs(c - center) > 1e-12))
        jitter = self.rng.uniform(-1.0, 1.0, size=lattice.shape) * cfg.spawn_jitter * r
        return lattice + c + jitter, shifted

    def block_plan(self) -> SpawnResult:
        """What a spawn_block would do with the room there is now, without doing it (no
        random draw): the requested count, the refusal or the drops for capacity and volume."""
        k = block_count(self.cfg)
        res = SpawnResult(requested=k, added=0)
        r = self.cfg.radius
        vol = float(self._particle_volume(np.array(r)))
        tank_room = PACKING_LIMIT * self.tank.volume()
        res.refused = block_refusal(self.cfg, self.tank.volume())
        if res.refused:
            return res
        waiting = self._pending.count if self._pending is not None else 0
        fit_cap = max(0, min(k, self.state.free - waiting))
        res.dropped_capacity = k - fit_cap
        used = float(self._particle_volume(self.state.radius[: self.state.n]).sum())
        fit_vol = max(0, int((tank_room - used - waiting * vol) // vol))
        take = min(fit_cap, fit_vol)
        res.dropped_full = fit_cap - take
        res.added = take  # to be placed now or later
        return res

    def spawn_block(self, center_tank: np.ndarray | None = None) -> SpawnResult:
        """Drop the scene's spawn block centred at ``center_tank`` (default: cfg.block_center).

        The whole block is delivered if the tank's capacity and volume can take it: its
        sites that overlap a particle (or lie outside the tank) move to the nearest free sites
        of the same lattice inside the tank; if the tank has none yet (a falling block fills
        it), they wait and the next ticks place them as room appears (``result.pending``;
        SPAWN_WAIT at most). Only what max_particles or the packing limit cannot take is
        dropped; a block larger than either is refused at once (``result.refused``), before
        any lattice is built.
        """
        plan = self.block_plan()
        if plan.refused:
            return plan
        take = plan.added
        pts, shifted = self.block_points(center_tank)
        if take < len(pts):  # keep the lowest sites (along world up), drop the top layers
            pts = pts[np.argsort(pts @ self.tank.rotation()[2], kind='stable')[:take]]
        now, later, moved = self._place_sites(pts)
        result = self.spawn(now) if len(now) else SpawnResult(requested=0, added=0)
        result.requested = plan.requested
        result.relocated = moved
        result.dropped_capacity += plan.dropped_capacity
        result.dropped_full += plan.dropped_full
        if len(later):
            self._pending = _PendingSites.join(self._pending, later, self.time + SPAWN_WAIT)
            result.pending = len(later)
        if shifted:
            result.clipped = max(result.clipped, result.added)
        return result

    def _place_sites(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
        """Split block sites [tank frame] into (placed now, waiting, how many of the placed
        were moved to free room). A site inside the tank
        that overlaps nothing is placed as it is; for the others the free sites of a lattice
        of the same spacing nearest to the block (not overlapping a particle or a placed site)
        are taken instead; what finds no free site waits (returned as given)."""
        r = self.cfg.radius
        # Inside: at most the spawn jitter away from the interior (spawn clips that much).
        inside, _ = self.tank.clip_inside(pts, r)
        ok = np.max(np.abs(inside - pts), axis=1) <= 0.25 * r if len(pts) else np.ones(0, bool)
        if ok.any():
            ok[ok] = self._unoccupied(pts[ok])
        placed, rest = pts[ok], pts[~ok]
        if len(rest) == 0:
            return placed, rest, 0
        extra = self._free_sites(pts.mean(axis=0), len(rest), placed)
        return np.concatenate([placed, extra]), rest[len(extra):], len(extra)

    def _free_sites(self, centre: np.ndarray, m: int, taken: np.ndarray) -> np.ndarray:
        """Up to m lattice sites [tank frame] inside the tank, nearest to ``centre`` first,
        overlapping no particle and none of the ``taken`` sites (k, 3) [tank frame]. The
        lattice (spacing 2.04 r, through ``centre``) is searched in a box around the centre
        that doubles until it holds m free sites or covers the tank (capped at
        FREE_SITES_MAX candidates)."""
        r = self.cfg.radius
        sp = 2.0 * r * 1.02
        lo = self.tank.vertices.min(axis=0) + r
        hi = self.tank.vertices.max(axis=0) - r
        half = sp * max(1.0, float(np.max(self.cfg.block)) / 2.0 + 1.0)
        while True:
            a = np.maximum(lo, centre - half)
            b = np.minimum(hi, centre + half)
            start = centre - np.floor((centre - a) / sp) * sp
            counts = np.floor((b - start) / sp + 1e-9).astype(np.int64) + 1
            if np.any(b < a) or float(np.prod(np.maximum(counts, 0))) > FREE_SITES_MAX:
                return np.zeros((0, 3))
            axes = [start[i] + sp * np.arange(max(int(counts[i]), 0)) for i in range(3)]
            g = np.stack([x.ravel() for x in np.meshgrid(*axes, indexing='ij')], axis=1)
            g = g[self.tank.clearance(g) >= r * (1.0 - 1e-9)]
            free = g[self._unoccupied(g, taken)] if len(g) else g
            covered = bool(np.all(a <= lo) and np.all(b >= hi))
            if len(free) >= m or covered:
                d = np.einsum('ij,ij->i', free - centre, free - centre)
                return free[np.argsort(d, kind='stable')[:m]]
            half *= 2.0

    def deliver_pending(self) -> None:
        """Place the waiting block sites that have room (once a tick: step() calls it; a caller
        may call it before step() to see what the delivery adds, e.g. its energy)."""
        if self._pending is None or self._delivered_at == self.tick:
            return
        self._delivered_at = self.tick
        self._deliver_pending()

    def _deliver_pending(self) -> None:
        """Place the waiting block sites that have room now; drop them at their deadline."""
        pend = self._pending
        if self.tick % PENDING_EVERY and self.time < pend.deadline and self.state.free:
            return
        # What max_particles can no longer take (an emitter or a spawn filled it) is dropped
        # now, not searched a place for until the deadline.
        keep = min(len(pend.pts), self.state.free)
        now, later, moved = self._place_sites(pend.pts[:keep])
        result = self.spawn(now) if len(now) else SpawnResult(requested=0, added=0)
        result.requested = len(pend.pts)
        result.dropped_capacity += len(pend.pts) - keep
        result.relocated = moved
        if len(later) and self.time < pend.deadline:
            self._pending = _PendingSites(later, pend.deadline)
            result.pending = len(later)
        else:
            self._pending = None
            result.dropped_occupied += len(later)
        if result.added or result.dropped:
            self.spawn_reports.append(result)
            del self.spawn_reports[:-100]  # a caller that never reads them keeps the last 100

    @property
    def pending_spawns(self) -> int:
        """Block sites still waiting for room."""
        return 0 if self._pending is None else self._pending.count

    def _unoccupied(self, pts_tank: np.ndarray, taken: np.ndarray | None = None) -> np.ndarray:
        """(k,) bool: which spawn sites [tank frame] overlap no existing particle (nor one of
        the ``taken`` sites [tank frame], radius cfg.radius)."""
        st = self.state
        n = st.n
        ok = np.ones(len(pts_tank), dtype=bool)
        others = st.pos[:n]
        rad_o = st.radius[:n]
        if taken is not None and len(taken):
            others = np.concatenate([others, self.tank.to_world(taken)])
            rad_o = np.concatenate([rad_o, np.full(len(taken), self.cfg.radius)])
        m = len(others)
        if m == 0 or len(pts_tank) == 0:
            return ok
        pts_w = self.tank.to_world(self.tank.clip_inside(pts_tank, self.cfg.radius)[0])
        pos = np.concatenate([others, pts_w])
        rad = np.concatenate([rad_o, np.full(len(pts_w), self.cfg.radius)])
        pi, pj = octree.pairs(pos, rad, len(pos), sort=False)
        hit = (pi < m) & (pj >= m)  # pairs are i < j: an occupied place i, a new site j
        ok[pj[hit] - m] = False
        return ok

    def _emit(self) -> None:
        cfg = self.cfg
        due = min(cfg.emit_max, int(math.floor(self.time / cfg.emit_interval + 1e-9)) + 1)
        while self.emitted < due:
            self.spawn(np.array([cfg.emit_position]), np.array([cfg.emit_velocity]))
            self.emitted += 1

    # ----------------------------------------------------------------- measures
    def gauge_heights(self) -> np.ndarray:
        """(G,) free-surface height above the tank floor [m] at each point of cfg.gauges
        (gauges.py; empty without gauges)."""
        return gauges.heights(self)

    def contact_overlap(self) -> float:
        """The largest ball-ball overlap r_i + r_j - |x_i - x_j| [m] now, over the contact
        solver's candidate pairs (its Verlet list holds every pair within reach), so it costs
        no neighbour search; 0 in scenes without ball contacts or before the first search."""
        cand, w = self._candidates, self._w
        if cand is None or cand.n != w.n or w.n != self.state.n or not len(cand.pi):
            return 0.0
        return float(balls.max_overlap(w.pos, w.radius, cand.pi, cand.pj))

    def metrics(self, overlap: bool = True) -> dict:
        """Measures of the current state (the keys of `water-tank run --json`).

        Args:
            overlap: also compute the largest ball overlap (builds a neighbour search once).
        """
        st, tk = self.state, self.tank
        n = st.n
        clear = np.empty(n)
        walls.wall_clearance(st.pos, st.radius, n, tk.world_normals, tk.world_offsets, clear)
        penetration = float(max(0.0, -clear.min())) if n else 0.0
        worst = 0.0
        if overlap and n > 1:
            pi, pj = octree.pairs(st.pos, st.radius, n, sort=False)
            worst = float(balls.max_overlap(st.pos, st.radius, pi, pj))
        mass = st.mass[:n]
        com = (mass @ st.pos[:n]) / mass.sum() if n else np.zeros(3)
        pe = float(self.cfg.gravity * (mass @ st.pos[:n, 2])) if n else 0.0
        return {
            'scene': self.cfg.scene,
            'particles': int(n),
            'sim_time': self.time,
            'steps': self.tick,
            'components': list(self.components),
            'finite': bool(integrate.all_finite(st.pos, st.vel, n)),
            'contained': bool(penetration <= 1e-9),
            'max_wall_penetration': penetration,
            'max_overlap': worst,
            'kinetic_energy': st.kinetic_energy(),
            'potential_energy': pe,
            'max_speed': float(integrate.max_speed(st.vel, n)),
            'com_world': [float(x) for x in com],
            'com_tank': [float(x) for x in tk.to_tank(com[None])[0]],
            'substeps': self.last_substeps,
            'asleep': self.asleep,  # balls at rest: ticks skip the solver (see asleep)
            **(self.fluid.metrics() if self.fluid is not None else {}),
        }


def _spheres(st: ParticleState | _Work) -> balls.Spheres:
    """The particle arrays of the state or its working copies as the ball kernels take them."""
    return balls.Spheres(st.pos, st.vel, st.omega, st.radius, st.inv_mass)


def block_count(cfg: Config) -> int:
    """Balls in the spawn block cfg.block (nx * ny * nz)."""
    nx, ny, nz = (int(round(b)) for b in cfg.block)
    return nx * ny * nz


def block_refusal(cfg: Config, tank_volume: float | None = None) -> str:
    """Why a spawn block of this configuration can never be spawned ('' if it can): more
    balls than max_particles, or more volume than the tank holds at PACKING_LIMIT."""
    k = block_count(cfg)
    if k > cfg.max_particles:
        nx, ny, nz = (int(round(b)) for b in cfg.block)
        return (f'the block of {nx}x{ny}x{nz} = {k} balls is more than '
                f'max_particles={cfg.max_particles}')
    vol = k * (4.0 / 3.0) * math.pi * cfg.radius ** 3
    room = PACKING_LIMIT * (Tank.box(cfg.tank_size).volume() if tank_volume is None
                            else tank_volume)
    if vol > room:
        return (f'the block of {k} balls of radius {cfg.radius:g} m needs {vol:.3g} m^3, more '
                f'than the tank holds ({room:.3g} m^3 at the packing limit {PACKING_LIMIT:g})')
    return ''


class _PendingSites:
    """Block sites [tank frame] waiting for room, and the sim time [s] they wait until."""

    def __init__(self, pts: np.ndarray, deadline: float) -> None:
        self.pts = pts
        self.deadline = deadline

    @property
    def count(self) -> int:
        return len(self.pts)

    @staticmethod
    def join(old: _PendingSites | None, pts: np.ndarray, deadline: float) -> _PendingSites:
        if old is None:
            return _PendingSites(pts, deadline)
        return _PendingSites(np.concatenate([old.pts, pts]), max(old.deadline, deadline))


def clamp_speeds(vel: np.ndarray, limit: float) -> tuple[np.ndarray, int]:
    """(k, 3) velocities [m/s] with each |v| scaled down to at most ``limit`` in its own
    direction (finite input; no overflow for components near float64's range), and how many
    were scaled."""
    scale = np.max(np.abs(vel), axis=1) if len(vel) else np.zeros(0)
    fast = scale > limit / math.sqrt(3.0)  # only these can exceed the limit
    if not fast.any():
        return vel, 0
    u = vel[fast] / scale[fast, None]  # direction without squaring a huge number
    norm = np.sqrt(np.einsum('ij,ij->i', u, u))
    over = norm > limit / scale[fast]
    out = vel.copy()
    rows = np.flatnonzero(fast)[over]
    out[rows] = u[over] * (limit / norm[over])[:, None]
    return out, int(over.sum())


class _Candidates:
    """A reusable candidate pair list (Verlet list) and its per-substep contact scratch."""

    def __init__(self, pi: np.ndarray, pj: np.ndarray, pos_at_build: np.ndarray,
                 margin: float, n: int) -> None:
        self.pi, self.pj = pi, pj
        self.pos_at_build = pos_at_build
        self.margin = margin
        self.n = n
        self.most_pairs = 0  # the most pairs any one particle is in
        self._contacts: balls.Contacts | None = None
        # What each candidate's contact ended the last substep with (warm starting); a new
        # list starts cold.
        p = len(pi)
        self.acc = balls.Accumulated(np.zeros(p), np.zeros((p, 3)), np.zeros((p, 3)),
                                     np.full(p, -2, np.int64))

    def ensure_scratch(self) -> None:
        if self._contacts is None:
            p = len(self.pi)
            self._contacts = balls.Contacts(
                np.empty(p, np.int64), np.empty(p, np.int64), np.empty((p, 3)), np.empty(p),
                np.empty(p), np.empty((p, 3)), np.empty((p, 3)), np.empty(p, np.int64),
                np.empty((p, 8)))

    def contacts(self) -> balls.Contacts:
        """The contact scratch as pair_contacts and solve_contacts take it."""
        return self._contacts


class _Work:
    """Working copies of the particle arrays in the solver's order (see REORDER_MIN)."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self.n = 0
        self.min_radius = 0.0
        self.pos = np.zeros((capacity, 3))
        self.vel = np.zeros((capacity, 3))
        self.omega = np.zeros((capacity, 3))
        self.radius = np.zeros(capacity)
        self.inv_mass = np.zeros(capacity)


class _ContactArrays:
    """Per-particle wall-contact scratch, allocated once at capacity."""

    def __init__(self, capacity: int, walls_count: int) -> None:
        self.wall_target = np.empty((capacity, walls_count))
        self.wall_lam = np.zeros((capacity, walls_count))
        self.wall_ft = np.zeros((capacity, walls_count, 3))
        self.wall_fr = np.zeros((capacity, walls_count, 3))
        self.touching = np.empty(capacity, np.int64)  # particles with a wall contact
        self.vel0 = np.empty((capacity, 3))  # velocities before the contact sweeps
        self.near = np.zeros(capacity, np.uint8)  # within the skin of a wall (wall_contacts)
        # Wall clearance [m] at the end of the last substep (clamp_inside), valid within a tick.
        self.clear = np.full(capacity, -np.inf)

    def walls(self) -> walls.WallScratch:
        """The wall-contact scratch as the wall kernels take it."""
        return walls.WallScratch(self.wall_target, self.wall_lam, self.wall_ft, self.wall_fr,
                                 self.near, self.clear)
