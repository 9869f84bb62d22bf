"""Tests of the water models (fluids/): kernels, sizing, PBF, Clavet and the water scenes."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numba
import numpy as np
import pytest
from scipy import integrate

from water_tank_sim import config, octree
from water_tank_sim.errors import ConfigError
from water_tank_sim.fluids import FLUID_MODELS, clavet, kernels, measures, pbf
from water_tank_sim.fluids.base import wall_shift
from water_tank_sim.scenes import water as water_scenes
from water_tank_sim.quaternion import quat_to_axis_angle
from water_tank_sim.scenes import SCENES
from water_tank_sim.simulator import Simulator

# Test sizes: a 0.4 m cube, spacing d = 0.04 m (10 x 10 particles a layer).
SMALL = {'tank_size': (0.4, 0.4, 0.4), 'radius': 0.02}
D = 0.04
DAM = {'tank_size': (0.6, 0.12, 0.3), 'radius': 0.0075, 'dam_width': 0.12}


def still(model: str, depth: float = 0.2, **kw) -> Simulator:
    """Still water in the small cube (the tilt scene with its tilt far away)."""
    scene = 'tilt_pbf' if model == 'pbf' else 'tilt_clavet'
    return Simulator(scene=scene, fluid_depth=depth, tilt_time=1000.0, **SMALL, **kw)


REST_SEEDS = (0, 1, 2)  # spawn jitters of the rest test (pbf: its median over these)


def settle(model: str, seed: int = 0) -> tuple[Simulator, dict, dict, float]:
    """Still water after 1 s and after 4 s, and its kinetic energy averaged over 3-4 s [J]."""
    sim = still(model, seed=seed)
    n0 = sim.state.n
    sim.run(1.0)
    early = sim.metrics()
    sim.run(2.0)
    ke = []
    for _ in range(round(sim.cfg.rate_hz)):
        sim.step()
        ke.append(sim.state.kinetic_energy())
    assert sim.state.n == n0
    return sim, early, sim.metrics(), float(np.mean(ke))


@pytest.fixture(scope='module')
def settled() -> dict[str, tuple[Simulator, dict, dict, float]]:
    """Still water of each model (seed 0), shared by the rest tests."""
    return {model: settle(model) for model in ('pbf', 'clavet')}


# ------------------------------------------------------------------------------ kernels
@pytest.mark.parametrize('kind', ['poly6', 'spiky'])
def test_kernel_zeroth_moment_is_one(kind):
    """The normalised kernels integrate to 1 over their support."""
    h = 0.08
    w = kernels.poly6_np if kind == 'poly6' else kernels.spiky_np
    total = integrate.quad(lambda r: float(w(r, h)) * 4.0 * math.pi * r * r, 0.0, h)[0]
    assert total == pytest.approx(1.0, rel=1e-10)
    hs = kernels.HalfSpace(kind, h)
    assert hs.total == pytest.approx(1.0, rel=1e-12)
    assert hs.f(0.0) == pytest.approx(0.5, rel=1e-12)       # half the support behind a plane
    assert hs.f(h) == 0.0 and hs.f(-h) == pytest.approx(1.0)


def test_spiky_gradient_matches_kernel_derivative():
    """spiky_grad_over_r * r is dW/dr of the spiky kernel (finite differences)."""
    h = 0.08
    cg = kernels.SPIKY_GRAD_NORM / h ** 6
    for r in (0.01, 0.03, 0.07):
        fd = (kernels.spiky_np(r + 1e-7, h) - kernels.spiky_np(r - 1e-7, h)) / 2e-7
        assert kernels.spiky_grad_over_r(r, h, cg) * r == pytest.approx(float(fd), rel=1e-6)
    assert kernels.spiky_grad_over_r(0.0, h, cg) == 0.0
    assert kernels.spiky_grad_over_r(h, h, cg) == 0.0


@pytest.mark.parametrize('kind', ['poly6', 'spiky', 'clavet1', 'clavet2', 'clavet3'])
@pytest.mark.parametrize('s', [0.0, 0.013, 0.04, 0.075, -0.02])
def test_halfspace_integrals_match_quadrature(kind, s):
    """F, A, G of a plane at signed distance s equal direct quadrature; A = -dF/ds."""
    h = 0.08
    hs = kernels.HalfSpace(kind, h)
    f, norm = kernels.SHAPES[kind]()
    def w(r):
        return norm / h ** 3 * f(r / h)
    total = integrate.quad(lambda r: w(r) * 4 * math.pi * r * r, 0, h)[0]
    a = abs(s)
    cap = integrate.quad(lambda r: w(r) * 2 * math.pi * r * (r - a), a, h)[0]
    f_ref = cap if s >= 0 else total - cap
    a_ref = integrate.quad(lambda r: w(r) * 2 * math.pi * r, a, h)[0]
    g_ref = integrate.quad(lambda r: w(r) * math.pi * (r * r - s * s), a, h)[0]
    assert hs.f(s) == pytest.approx(f_ref, rel=1e-9, abs=1e-14)
    assert hs.a(s) == pytest.approx(a_ref, rel=1e-9, abs=1e-14)
    assert hs.g(s) == pytest.approx(g_ref, rel=1e-9, abs=1e-14)
    e = 1e-7
    assert -(hs.f(s + e) - hs.f(s - e)) / (2 * e) == pytest.approx(a_ref, rel=1e-5)


def test_rest_lattice_is_at_rest_density():
    """Spacing d = 2r, mass rho0 d^3, h = 2d: the poly6 sum of the rest lattice is rho0 (1 %)."""
    d, h = D, 2 * D
    off = kernels.lattice_offsets(d, h)
    assert len(off) == 26
    rho = d ** 3 * (kernels.poly6_np(0.0, h) + kernels.poly6_np(np.linalg.norm(off, axis=1),
                                                                  h).sum())
    assert rho == pytest.approx(1.0, abs=0.01)


@pytest.mark.parametrize('kind,scale', [('poly6', 1.0), ('clavet2', 8.0), ('clavet3', 8.0)])
def test_wall_shift_gives_first_layer_the_interior_density(kind, scale):
    """With the calibrated shift, the wall continuum replaces the missing lattice layers."""
    d, h = D, 2 * D
    shift = wall_shift(kind, d, h, scale)
    off = kernels.lattice_offsets(d, h)
    r = np.linalg.norm(off, axis=1)
    w = kernels.poly6_np(r, h) * d ** 3 if kind == 'poly6' else (1 - r / h) ** int(kind[-1])
    hs = kernels.HalfSpace(kind, h, scale)
    first = w[off[:, 2] > -d / 2].sum() + hs.f(d / 2 + shift)
    assert first == pytest.approx(w.sum(), rel=1e-9)
    assert abs(shift) < 0.1 * d


# ------------------------------------------------------------------------------ registry
def test_models_and_scenes_are_registered():
    """Every model is selectable, each water scene picks exactly one (flip's have no suffix)."""
    assert set(FLUID_MODELS) >= {'pbf', 'clavet', 'flip'}
    for name in ('dam_break', 'tilt', 'pour', 'slosh'):
        for suffix, model in (('', 'flip'), ('_pbf', 'pbf'), ('_clavet', 'clavet')):
            comps = set(SCENES[name + suffix].components)
            assert model in comps and len(comps & set(FLUID_MODELS)) == 1
    sim = Simulator(scene='tilt_clavet', **SMALL)
    assert type(sim.fluid).__name__ == 'Clavet'


def test_core_imports_no_ros():
    """The fluid core imports nothing from ROS."""
    code = ('import sys, water_tank_sim.simulator, water_tank_sim.fluids; '
            'print(any(m.split(".")[0] in ("rclpy", "rosbags") for m in sys.modules))')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == 'False'


def test_sizing_is_tied_together():
    """Mass, smoothing radius and volume follow from radius and rest density."""
    sim = still('pbf')
    f = sim.fluid
    assert f.spacing == pytest.approx(2 * sim.cfg.radius)
    assert f.h == pytest.approx(sim.cfg.smoothing_ratio * f.spacing)
    assert f.mass == pytest.approx(sim.cfg.density * f.spacing ** 3)
    m = sim.metrics()
    # 10 x 10 x 5 lattice cells of d^3 fill 0.4 x 0.4 x 0.2 exactly
    assert m['particles'] == 500
    assert m['volume_m3'] == pytest.approx(0.4 * 0.4 * 0.2)
    np.testing.assert_allclose(sim.state.mass[:sim.state.n], f.mass)


# ------------------------------------------------------------------------------ water at rest
@pytest.mark.parametrize('model,limit', [('pbf', 0.01), ('clavet', 0.05)])
def test_water_at_rest(settled, model, limit):
    """Still water: small density error, flat surface, contained, kinetic energy decays."""
    sim, early, m, ke = settled[model]
    assert m['finite'] and m['contained']
    assert m['density_error_mean'] < limit
    assert m['surface_deviation_m'] < 2 * sim.cfg.radius     # flat within one diameter
    assert m['surface_tilt_deg'] < 3.0
    assert m['kinetic_energy'] < 0.5 * early['kinetic_energy']
    # What is left is the method's noise floor, tiny next to the potential energy scale
    # m g H: the energy averaged over the last second (an instant's value scatters ~2x with
    # the jitter and the rounding), for pbf the median over three spawn jitters. The limit,
    # 1.6e-4 m g H (an rms speed of 2.5 cm/s), is 1.5x above that floor with the defaults and
    # below what pbf keeps without its XSPH smoothing (about 3x the floor).
    if model == 'pbf':
        ke = float(np.median([ke] + [settle(model, seed)[3] for seed in REST_SEEDS[1:]]))
    assert ke < 1.6e-4 * m['volume_m3'] * 1000 * 9.81 * 0.2
    assert m['volume_m3'] == pytest.approx(0.032)
    if model == 'pbf':
        assert m['solver_density_error_mean'] < 0.01


@pytest.mark.parametrize('model', ['pbf', 'clavet'])
def test_pressure_grows_with_depth(settled, model):
    """At rest pressure (PBF) or density (Clavet, compressible) rises monotonically from the
    surface to the floor, and the pressure difference is roughly hydrostatic."""
    sim = settled[model][0]
    prof = measures.depth_profile(sim.fluid, bins=4)
    p, rho, depth = prof['pressure_pa'], prof['density'], prof['depth_m']
    assert np.all(np.diff(depth) > 0)
    slope = (p[-1] - p[0]) / (depth[-1] - depth[0])
    assert 0.7 * 1000 * 9.81 < slope < 2.0 * 1000 * 9.81
    if model == 'pbf':
        # the multiplier pressure is monotone; the density is flat below the surface bin
        assert np.all(np.diff(p) > 0)
        # within 0.15 % (0.10-0.14 % at one substep of 6 accelerated iterations; 0.1 % at the
        # former 4 substeps of 4 with XSPH)
        assert np.all(np.abs(rho[1:] / 1000 - 1) < 1.5e-3)
    else:
        # weakly compressible (c = 10 sqrt(2 g H)): the hydrostatic compression g D / c^2 is
        # ~0.2 %, below the ~1 % by which the SPH density of a settled packing differs from
        # the lattice's, so the density is flat within 2 % below the surface bin; the pressure
        # rises monotonically and the deepest bin's own kernel sums are compressed by g D / c^2
        assert np.all(np.diff(p) > 0)
        assert np.all(np.abs(rho[1:] / 1000 - 1) < 0.02)
        f = sim.fluid
        n = sim.state.n
        z = sim.state.pos[:n, 2]
        deep = z <= np.quantile(z, 0.2)
        top = measures.surface_fit(sim.state.pos[:n], f.spacing)['surface_height_m']
        squeeze = float(np.mean(f.rho_hat[:n][deep])) / f.rho0_hat - 1
        assert squeeze == pytest.approx(9.81 * float(np.mean(top - z[deep]))
                                        / f.sound_speed() ** 2, rel=0.5)


def test_pbf_reports_density_error_every_substep():
    """The solver's own error is updated each substep; a tolerance stops it early."""
    sim = still('pbf', pbf_tolerance=0.5)
    sim.step()
    assert sim.fluid.last_iterations == 0          # a loose tolerance needs no iteration
    sim = still('pbf')
    sim.step()
    assert sim.fluid.last_iterations == sim.cfg.pbf_iterations
    assert sim.metrics()['solver_iterations'] == sim.cfg.pbf_iterations
    assert sim.fluid.last_error[1] >= sim.fluid.last_error[0] >= 0.0


# ------------------------------------------------------------------------------ pbf and dt
def _fastest_after(sim: Simulator, duration: float) -> float:
    sim.run(duration)
    return float(np.linalg.norm(sim.state.vel[:sim.state.n], axis=1).max())


def test_pbf_still_lattice_stays_still_at_any_substeps():
    """The spawned lattice without gravity does not start moving, however small the substep.
    Before issue #6 the walls' summed half-spaces (+11 % in a corner), the lattice's 1 %
    excess of the poly6 sum and the spawn jitter were removed in one substep and became a
    speed ~ 1 / dt: 0.25 m/s at 1 substep, 2.3 m/s at 16 after 0.1 s."""
    speeds = {}
    for subs in (1, 16):
        speeds[subs] = _fastest_after(still('pbf', gravity=0.0, substeps=subs), 0.1)
        # without the artificial pressure (which pushes the free surface out) it is at rest
        # (no XSPH smoothing since issue 17: the fastest reaches 0.4 mm/s at 1 substep and
        # 6-8 mm/s at 16, where any residual correction becomes a speed ~ 1 / dt)
        assert _fastest_after(still('pbf', gravity=0.0, substeps=subs, pbf_scorr=0.0),
                              0.1) < 0.01
    # s_corr pushes the free surface out where no gravity holds it, at a speed that grows
    # with pbf_scorr: bounded in proportion to it (0.05 m/s at 0.004)
    assert max(speeds.values()) < 12.5 * config.SPEC_BY_NAME['pbf_scorr'].default, speeds
    assert speeds[16] < 1.5 * speeds[1], speeds  # s_corr is a force: the same at any dt


def test_pbf_walls_meet_as_a_union():
    """Where walls meet, the unjittered lattice is not over-dense (summed half-spaces gave
    +4 % at an edge and +11 % in a corner); no lattice site is more than 0.5 % compressed."""
    sim = still('pbf', spawn_jitter=0.0)
    lo, hi = water_scenes.tank_box(sim)
    hi = hi.copy()
    hi[2] = lo[2] + 0.2
    pts = water_scenes.lattice(sim, lo, hi)
    n = sim.state.n
    assert len(pts) == n
    sim.state.pos[:n] = sim.tank.to_world(pts)
    rho, _ = sim.fluid.measure_density()
    dev = rho / sim.fluid.rho0 - 1.0
    assert dev.max() < 0.005
    corner = np.argmin(np.linalg.norm(pts - (lo + sim.cfg.radius), axis=1))
    assert -0.02 < dev[corner] < 0.005
    interior = np.argmin(np.linalg.norm(pts - np.array([0.0, 0.0, -0.1]) - 0.02, axis=1))
    assert dev[interior] == pytest.approx(0.0, abs=1e-9)  # normalised by the lattice sum


def _cell_decay(model: str, nu: float, substeps: int, duration: float = 0.5, **kw) -> float:
    """Kinetic energy left after ``duration`` of the cellular flow psi = A cos(pi x / L)
    cos(pi y / L) in the small cube (L its width, no gravity): an exact Navier-Stokes solution
    between free-slip walls (no flow through them, no shear stress on them), whose energy
    decays as exp(-4 nu (pi / L)^2 t)."""
    sim = still(model, gravity=0.0, substeps=substeps, fluid_cfl=0.0, pbf_scorr=0.0,
                viscosity=nu, **kw)
    n = sim.state.n
    k = np.pi / SMALL['tank_size'][0]
    x, y = sim.state.pos[:n, 0], sim.state.pos[:n, 1]
    u = 0.02  # A k [m/s]
    sim.state.vel[:n, 0] = -u * np.cos(k * x) * np.sin(k * y)
    sim.state.vel[:n, 1] = u * np.sin(k * x) * np.cos(k * y)
    e0 = sim.state.kinetic_energy()
    sim.run(duration)
    return sim.state.kinetic_energy() / e0


def test_viscosity_is_a_kinematic_viscosity():
    """cfg.viscosity is nu [m^2/s]: the cellular flow's energy decays as exp(-4 nu k^2 t)
    (the SPH Laplacian within 25 % of that rate at this coarse resolution, once the method's
    own loss without viscosity is taken out), the same at 1 and 4 substeps."""
    nu, t = 2e-3, 0.5
    k = np.pi / SMALL['tank_size'][0]
    free = _cell_decay('pbf', 0.0, 1, t)
    decay = {subs: _cell_decay('pbf', nu, subs, t) for subs in (1, 4)}
    rate = -np.log(decay[1] / free) / (4 * k * k * t)  # the nu the decay implies
    assert rate == pytest.approx(nu, rel=0.25), (decay, free)
    assert decay[4] == pytest.approx(decay[1], rel=0.05), decay


def test_clavet_viscosity_runs_where_it_is_resolved():
    """Clavet's physical viscosity pass: a viscous fluid (nu = 2e-3) loses the cellular flow's
    energy faster than nu = 0; water's nu at this resolution changes velocities by under
    clavet.NU_RESOLVED per substep, so that pass is skipped and the run equals nu = 0."""
    viscous, free = _cell_decay('clavet', 2e-3, 1, 0.2), _cell_decay('clavet', 0.0, 1, 0.2)
    assert viscous < 0.99 * free, (viscous, free)
    water = config.SPEC_BY_NAME['viscosity'].default
    assert _cell_decay('clavet', water, 1, 0.2) == free


def test_walls_are_free_slip():
    """At the defaults (water's nu) the cellular flow, fastest along the walls, keeps its
    energy: the walls do not brake it (before issue 17 the XSPH wall term made them no-slip
    and held water in corners)."""
    nu = config.SPEC_BY_NAME['viscosity'].default
    assert nu == 1e-6
    assert _cell_decay('pbf', nu, 1, pbf_xsph=0.0) > 0.95  # the walls alone (XSPH is not theirs)


def test_pbf_scorr_is_a_force():
    """The artificial pressure per iteration scales with dt^2 and spreads over iterations."""
    dt = pbf.REFERENCE_DT
    assert pbf.scorr_multiplier(0.004, dt, 1) == pytest.approx(0.004)
    assert pbf.scorr_multiplier(0.004, dt / 2, 4) == pytest.approx(0.004 / 16)


def test_pbf_new_water_is_relaxed_to_rest_density():
    """Spawned water starts with no particle compressed by more than REST_TOL (relax moves
    positions only; velocities are untouched)."""
    sim = still('pbf', gravity=0.0)
    rho, _ = sim.fluid.measure_density()
    assert rho.max() / sim.fluid.rho0 - 1 < 2 * pbf.REST_TOL
    assert sim.fluid.rest_iterations > 0
    assert not sim.state.vel[:sim.state.n].any()


# ------------------------------------------------------------------------------ walls
@pytest.mark.parametrize('model', ['pbf', 'clavet'])
def test_walls_carry_their_motion_without_bounce(model):
    """A drop hitting the floor does not bounce (no reflected velocity), and water resting on a
    rising floor moves with it (velocity from positions carries the wall motion)."""
    scene = 'tilt_pbf' if model == 'pbf' else 'tilt_clavet'
    sim = Simulator(scene=scene, fluid_depth=0.0, tilt_time=1000.0, **SMALL)
    sim.spawn(np.array([[0.0, 0.0, -0.1]]), np.array([[0.0, 0.0, -2.0]]))
    sim.run(0.2)
    assert sim.state.pos[0, 2] == pytest.approx(-0.2 + sim.cfg.radius, abs=1e-9)
    assert abs(sim.state.vel[0, 2]) < 0.05                   # came to rest, no rebound
    sim.driver.set_cmd_vel(np.array([0.0, 0.0, 0.3]), np.zeros(3), sim.time)
    sim.run(0.5)
    assert sim.tank.velocity[2] == pytest.approx(0.3)
    assert sim.state.vel[0, 2] == pytest.approx(0.3, abs=0.02)
    assert sim.metrics()['contained']


def test_water_substeps_survive_a_non_finite_speed():
    """A water particle at inf speed asks for max_substeps instead of dividing by a zero step."""
    sim = still('pbf')
    sim.state.vel[0, 0] = math.inf
    assert sim.substeps_for_tick() == sim.cfg.max_substeps
    sim.state.vel[0, 0] = math.nan
    assert 1 <= sim.substeps_for_tick() <= sim.cfg.max_substeps


def test_cfl_counts_wall_speed_and_clavet_stiffness():
    """Substeps grow with wall speed |v| + |omega| R, and with clavet's stiffness."""
    sim = still('pbf')
    base_n = sim.substeps_for_tick()
    sim.tank.omega = np.array([0.0, 0.0, 30.0])   # rim speed |omega| R = 8.5 m/s (water: CFL on h)
    assert sim.substeps_for_tick() > base_n
    soft = still('clavet')
    stiff = still('clavet', fluid_stiffness=4.0)
    need = soft.fluid.min_substeps(soft.cfg.dt)
    assert soft.substeps_for_tick() == max(need, soft.cfg.substeps)
    assert stiff.fluid.min_substeps(stiff.cfg.dt) >= 2 * need - 1    # c doubles
    assert stiff.substeps_for_tick() >= stiff.fluid.min_substeps(stiff.cfg.dt)
    c = soft.fluid
    dt_sub = soft.cfg.dt / soft.substeps_for_tick()
    assert clavet.KAPPA_MAX / 2 < c.kappa(dt_sub) <= clavet.KAPPA_MAX


def test_clavet_sound_speed_is_a_property_of_the_fluid():
    """c = sqrt(fluid_stiffness) 10 sqrt(2 g H) (H the tank height), whatever the time step;
    a tick too long for it gets the substeps it needs, or is refused with the reason."""
    ref = still('clavet').fluid
    assert ref.sound_speed0 == pytest.approx(10 * math.sqrt(2 * 9.81 * 0.4))
    for kw in ({'rate_hz': 10.0, 'max_substeps': 256}, {'substeps': 2}, {'substeps': 50}):
        other = still('clavet', **kw)
        assert other.fluid.sound_speed() == ref.sound_speed()
        assert other.fluid.kappa(other.cfg.dt / other.substeps_for_tick()) <= clavet.KAPPA_MAX
    assert still('clavet', fluid_stiffness=9.0).fluid.sound_speed() == pytest.approx(
        3 * ref.sound_speed())
    with pytest.raises(ConfigError, match=r'rate_hz=1 needs \d+ substeps per tick'):
        still('clavet', rate_hz=1.0)
    slow = still('clavet', rate_hz=1.0, max_substeps=4096)
    assert slow.substeps_for_tick() >= slow.fluid.min_substeps(1.0)


def test_clavet_relaxation_factor_is_stable_with_perturbation():
    """At the default stiffness number a kicked, gravity-free full tank calms down."""
    sim = still('clavet', depth=0.4, gravity=0.0)
    n = sim.state.n
    sim.state.vel[:n] = np.random.default_rng(3).normal(0.0, 0.2, (n, 3))
    ke0 = sim.state.kinetic_energy()
    sim.run(1.0)
    assert sim.metrics()['finite']
    assert sim.state.kinetic_energy() < 0.5 * ke0


def test_clavet_displacements_are_the_energy_gradient():
    """Step 4 is dt^2 times -grad Phi / m (pairs, near pairs and the walls' union where they
    meet), checked by central differences on a jammed cluster in a corner."""
    sim = Simulator(scene='tilt_clavet', fluid_depth=0.0, tilt_time=1000.0, **SMALL)
    f = sim.fluid
    lo = -0.2 + sim.cfg.radius
    pts = lo + np.random.default_rng(1).uniform(0.0, 2.5 * D, (40, 3))  # ~1.7x compressed
    sim.spawn(pts)
    f.adopt()                      # masses only: the cluster stays jammed
    st = sim.state
    n = st.n
    assert f.internal_energy() > 0.0
    start, nbr = octree.neighbor_csr(st.pos, 0.0, n, extra=f.h)
    k, k_near, _, _ = f.constants()
    rows = clavet.Rows(start=start, stop=start[1:], nbr=nbr)
    clavet.clavet_density(st.pos, n, rows, f.walls(), f.h, clavet.NO_CUT, f.rho_hat,
                          f.rho_near_hat)
    dx = np.zeros((st.capacity, 3))
    clavet.clavet_relax(st.pos, n, rows, f.walls(), f.h, 1.0, f.stiffness(k, k_near),
                        f.rho_hat, f.rho_near_hat, dx)
    eps = 1e-7
    for i in (0, 7, 19):
        for a in range(3):
            x0 = st.pos[i, a]
            st.pos[i, a] = x0 + eps
            up = f.internal_energy()
            st.pos[i, a] = x0 - eps
            down = f.internal_energy()
            st.pos[i, a] = x0
            grad = (up - down) / (2 * eps)
            assert dx[i, a] == pytest.approx(-grad / f.mass, rel=1e-4, abs=1e-6 * abs(k))


def test_clavet_new_water_starts_at_rest():
    """Spawned water is relaxed until it stores < REST_TOL m g H, moving by far less than d."""
    clav = Simulator(scene='dam_break_clavet', **DAM)
    lattice = Simulator(scene='dam_break_pbf', **DAM)  # same lattice and jitter, not relaxed
    n = clav.state.n
    mass = float(clav.state.mass[:n].sum())
    assert clav.fluid.internal_energy() < clavet.REST_TOL * mass * 9.81 * 0.3
    moved = np.linalg.norm(clav.state.pos[:n] - lattice.state.pos[:n], axis=1)
    assert moved.max() < 0.05 * clav.fluid.spacing
    clav.run(0.05)
    assert clav.fluid._relaxed == n                   # stepping does not relax them again


def test_clavet_energy_does_not_grow_in_a_stiff_dam_break():
    """10x stiffness (c = 108 m/s): KE + PE never exceeds E0 by 1 % (the stored energy of a
    lattice with tension and a mirrored near-pressure used to add 11 % in the first tick), and
    KE + PE + Phi only falls (the scheme is dissipative)."""
    sim = Simulator(scene='dam_break_clavet', fluid_stiffness=10.0, max_substeps=128)
    st = sim.state
    floor = -0.3
    def mech():
        n = st.n
        return st.kinetic_energy() + 9.81 * float(st.mass[:n] @ (st.pos[:n, 2] - floor))
    e0 = mech()
    total = e0 + sim.fluid.internal_energy()
    for _ in range(15):
        sim.step()
        e = mech()
        assert e <= 1.01 * e0
        now = e + sim.fluid.internal_energy()
        assert now <= total + 1e-6 * e0
        total = now
    assert sim.last_substeps == sim.fluid.min_substeps(sim.cfg.dt) == 73
    assert st.kinetic_energy() > 0.05 * e0            # it is flowing


def test_clavet_same_seed_same_result():
    """Clavet is deterministic too, with or without measures between ticks (the reused
    neighbour rows and the rest relaxation depend on the state only)."""
    def run(measure: bool) -> dict:
        sim = Simulator(scene='dam_break_clavet', seed=3, **DAM)
        for _ in range(12):
            sim.step()
            if measure:
                sim.metrics()
        return sim.state.copy_arrays()
    a, b, c = run(False), run(False), run(True)
    for key in ('pos', 'vel'):
        np.testing.assert_array_equal(a[key], b[key])
        np.testing.assert_array_equal(a[key], c[key])


# ------------------------------------------------------------------------------ tilt
def test_tilt_levels_the_surface_in_the_world():
    """tilt: the tank turns 30 deg through the orientation input; the surface ends level."""
    sim = Simulator(scene='tilt_pbf', fluid_depth=0.16, tilt_time=0.5, **SMALL)
    sim.run(0.4)
    assert quat_to_axis_angle(sim.tank.orientation)[0] == 0.0
    sim.run(5.1)
    angle, axis = quat_to_axis_angle(sim.tank.orientation)
    assert math.degrees(angle) == pytest.approx(30.0, abs=1e-6)
    np.testing.assert_allclose(axis, [1.0, 0.0, 0.0], atol=1e-9)
    m = sim.metrics()
    assert m['contained'] and m['finite']
    assert m['surface_tilt_deg'] < 3.0
    assert m['density_error_mean'] < 0.01


# ------------------------------------------------------------------------------ dam break
def dam_run(model: str, seed: int = 0, duration: float = 0.5) -> tuple[Simulator, list[dict]]:
    scene = 'dam_break_pbf' if model == 'pbf' else 'dam_break_clavet'
    sim = Simulator(scene=scene, seed=seed, **DAM)
    out = [sim.metrics()]
    for _ in range(int(round(duration / 0.05))):
        sim.run(0.05)
        out.append(sim.metrics())
    return sim, out


@pytest.mark.parametrize('model', ['pbf', 'clavet'])
def test_dam_break_front_advances_and_column_falls(model):
    """The surge front advances monotonically, the column height falls, nothing escapes."""
    sim, ms = dam_run(model)
    a = sim.cfg.dam_width
    front = np.array([m['front_position_m'] for m in ms])
    height = np.array([m['column_height_m'] for m in ms])
    assert front[0] == pytest.approx(a, abs=1e-3) and height[0] == pytest.approx(2 * a, abs=1e-3)
    assert np.all(np.diff(front) >= -1e-9)
    assert np.all(np.diff(height) <= 1e-9)
    assert front[-1] > 3 * a and height[-1] < a
    # Martin & Moyce (1952): Z = x / a ~ 2.9 at T = t sqrt(2 g / a) = 2.56 (t = 0.2 s here)
    assert 2.3 < front[4] / a < 3.6
    assert all(m['contained'] and m['finite'] for m in ms)
    assert ms[-1]['volume_m3'] == pytest.approx(ms[0]['volume_m3'])


def test_dam_break_same_seed_same_result():
    """Same seed, same result (bit for bit); another seed differs."""
    a, _ = dam_run('pbf', seed=4, duration=0.2)
    b, _ = dam_run('pbf', seed=4, duration=0.2)
    c, _ = dam_run('pbf', seed=5, duration=0.2)
    sa, sb, sc = (s.state.copy_arrays() for s in (a, b, c))
    for key in ('pos', 'vel'):
        np.testing.assert_array_equal(sa[key], sb[key])
    assert not np.array_equal(sa['pos'], sc['pos'])
    a.reset()
    a.run(0.2)
    np.testing.assert_array_equal(a.state.copy_arrays()['pos'], sa['pos'])


# ------------------------------------------------------------------------------ pour
@pytest.mark.parametrize('scene', ['pour', 'pour_pbf', 'pour_clavet'])
def test_pour_fills_the_tank(scene):
    """The nozzle emits discs one spacing apart and the water collects inside the tank."""
    sim = Simulator(scene=scene, **SMALL, emit_position=(0.0, 0.0, 0.1),
                    emit_velocity=(0.0, 0.0, -1.0), nozzle_radius=0.04, emit_max=450)
    assert sim.state.n == 0
    m0 = sim.metrics()
    assert m0['particles'] == 0 and m0['volume_m3'] == 0.0
    sim.run(1.0)
    # 1 m/s over d = 0.04 m: a disc of 5 every 1/25 s from t = 0, due at the 60 tick starts
    assert sim.state.n == 5 * 25
    sim.run(3.0)
    assert sim.state.n == 450                      # emit_max: 90 discs, done by t = 3.6 s
    m = sim.metrics()
    assert m['contained'] and m['finite']
    assert m['volume_m3'] == pytest.approx(450 * D ** 3)


# ------------------------------------------------------------------------------ measures
def test_metrics_are_json_and_complete(settled):
    """Every required measure is there and the dict is strict JSON."""
    sim = settled['pbf'][0]
    m = sim.metrics()
    for key in ('density_error_mean', 'density_error_max', 'surface_tilt_deg', 'volume_m3',
                'kinetic_energy', 'solver_density_error_mean', 'fluid_model'):
        assert key in m
    json.dumps(m, allow_nan=False)
    _, ms = dam_run('clavet', duration=0.05)
    assert 'front_position_m' in ms[-1] and 'column_height_m' in ms[-1]
    json.dumps(ms[-1], allow_nan=False)


def test_colours_by_depth_and_speed(settled):
    """Colours are (n, 3) uint8; deeper water is darker, values span [0, 1]."""
    sim = settled['pbf'][0]
    n = sim.state.n
    rgb = sim.fluid.colors('depth')
    assert rgb.shape == (n, 3) and rgb.dtype == np.uint8
    vals = sim.fluid.color_values('depth')
    z = sim.state.pos[:n, 2]
    assert vals.min() == 0.0 and vals.max() == pytest.approx(1.0)
    top, bottom = z > np.quantile(z, 0.8), z < np.quantile(z, 0.2)
    assert rgb[bottom].astype(int).sum() < rgb[top].astype(int).sum()
    speed = sim.fluid.color_values('speed')
    assert np.all((speed >= 0) & (speed <= 1))
    assert sim.fluid.colors().shape == (n, 3)          # cfg.fluid_color default
    with pytest.raises(ValueError, match='colour mode'):
        sim.fluid.color_values('temperature')


def test_colour_map_pass_equals_numpys_interpolation():
    """The cloud's one-pass colour map gives np.rint(np.interp(...)) per channel exactly: at
    random values, at every node and either side of it, and at the ends."""
    from water_tank_sim import cloudcols

    rng = np.random.default_rng(3)
    for cmap in (measures.DEPTH_MAP, measures.SPEED_MAP):
        nodes = np.ascontiguousarray(cmap[:, 0])
        values = np.ascontiguousarray(cmap[:, 1:])
        vals = np.concatenate([rng.random(20_000), np.linspace(0.0, 1.0, 10_001), nodes,
                               np.nextafter(nodes, 2.0), np.nextafter(nodes, -1.0).clip(0.0)])
        expect = np.rint(np.stack([np.interp(vals, nodes, values[:, c]) for c in range(3)],
                                  axis=1)).astype(np.uint8)
        got = np.empty((len(vals), 3), np.uint8)
        cloudcols.map_colors(vals, nodes, values, cloudcols.map_slopes(nodes, values), got)
        assert np.array_equal(got, expect)


def test_column_depths_equal_the_sorted_column_tops():
    """The node's depth colour (one pass per bin) gives the depths of the sorted column tops
    that the surface fit uses, bit for bit, on scattered points with tied heights."""
    from water_tank_sim import cloudcols
    from water_tank_sim.fluids import measures

    rng = np.random.default_rng(3)
    for n in (1, 7, 2000):
        pos = rng.random((n, 3)) - 0.5
        pos[::5, 2] = 0.1  # ties at a column's top
        tops, bin_of = measures._column_tops(pos, 0.05)
        out = np.empty(n)
        cloudcols.column_depths(pos, 0.05, out)
        assert np.array_equal(out, pos[tops[bin_of], 2] - pos[:, 2])


def test_surface_fit_of_a_known_plane():
    """surface_fit recovers the tilt of a tilted lattice of particles."""
    rng = np.random.default_rng(0)
    g = np.stack(np.meshgrid(np.arange(20), np.arange(20), np.arange(4), indexing='ij'),
                 -1).reshape(-1, 3) * D
    g = g.astype(float) + rng.uniform(-0.001, 0.001, g.shape)
    slope = math.tan(math.radians(10.0))
    g[:, 2] += slope * g[:, 0]
    fit = measures.surface_fit(g, D)
    assert fit['surface_tilt_deg'] == pytest.approx(10.0, abs=0.3)
    assert fit['surface_deviation_m'] < D


@pytest.mark.slow
@pytest.mark.parametrize('scene', ['dam_break_pbf', 'tilt_pbf', 'pour_pbf', 'dam_break_clavet',
                                   'tilt_clavet', 'pour_clavet'])
def test_default_scenes_run(scene):
    """The default-size scenes run a few seconds and stay sane."""
    sim = Simulator(scene=scene)
    sim.run(3.0)
    m = sim.metrics()
    assert m['finite'] and m['contained'] and m['particles'] > 0
    assert m['density_error_mean'] < (0.02 if 'clavet' not in scene else 0.05)


@pytest.mark.parametrize('threads', [1, 2])
def test_neighbor_rows_match_the_octree(threads):
    """The fluids' own row builder gives octree.neighbor_csr's rows entry for entry (random
    cloud with duplicate points and a clustered corner), at any thread count."""

    from water_tank_sim import octree
    from water_tank_sim.fluids.base import neighbor_rows

    rng = np.random.default_rng(7)
    pos = np.concatenate([rng.random((3000, 3)), 0.01 * rng.random((300, 3))])
    pos[100:110] = pos[0]  # coincident points
    old = numba.get_num_threads()
    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    try:
        for reach in (0.05, 0.08):  # both on the grid path (no octree fallback)
            from water_tank_sim import cellgrid
            assert cellgrid.grid_dims(pos.min(0), pos.max(0), reach, len(pos)) is not None
            start, nbr = neighbor_rows(pos, len(pos), reach)
            ref_start, ref_nbr = octree.neighbor_csr(pos, 0.0, len(pos), extra=reach)
            np.testing.assert_array_equal(start, ref_start)
            np.testing.assert_array_equal(nbr, ref_nbr)
    finally:
        numba.set_num_threads(old)


def test_pbf_iterates_a_released_deep_column_down_to_max_error():
    """A dam-break column 60 particles deep (18,648 at r = 5.3 mm), released at once: the
    fixed 3 iterations leave it compressed (mean > 2 % in its first ticks, its base buckles
    and sprays); pbf_max_iterations lets a substep go on until the mean is <= pbf_max_error."""

    def first_ticks(**kw):
        sim = Simulator(scene='dam_break_pbf', radius=0.005313, max_particles=30000, **kw)
        errors, iterations = [], []
        for _ in range(4):
            sim.step()
            errors.append(sim.fluid.last_error[0])
            iterations.append(sim.fluid.last_iterations)
        return sim, errors, iterations

    fixed, errors, _ = first_ticks(pbf_max_iterations=3)
    assert max(errors) > 2 * fixed.cfg.pbf_max_error       # the case needs the extra iterations
    sim, errors, iterations = first_ticks()
    assert max(iterations) > sim.cfg.pbf_iterations
    assert max(errors) <= sim.cfg.pbf_max_error


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason='needs 2 Numba threads')
@pytest.mark.parametrize('scene', ['dam_break_pbf', 'tilt_pbf'])
def test_pbf_same_bits_at_one_and_two_threads(scene):
    """A pbf run gives the same positions and velocities, bit for bit, on 1 and 2 threads
    (every pair pass sums each row in one fixed order, whatever the threads)."""
    out = []
    for threads in (1, 2):
        sim = Simulator(config.make_config({'scene': scene, 'tilt_time': 0.05}))
        sim.threads = threads
        for _ in range(12):
            sim.step()
        n = sim.state.n
        out.append(sim.state.pos[:n].tobytes() + sim.state.vel[:n].tobytes())
    assert out[0] == out[1]
