"""Resolution study: error against run time over particle size and time step, for the dam break
(against Martin & Moyce 1952) and the sloshing case (against linear wave theory)."""

# Each setting is a particle radius and a substep floor (the CFL rule stays on, as in the
# scenes) of one model on one case, run once from its scene's lattice; its cost is the wall
# time in Simulator.step() per simulated second (single-threaded at these sizes, after a
# warm-up), its errors are against the published experiment or the analytic reference, never
# against a finer run:
#   dam_break (fluids/dambreak.py): a = 0.12 m column in a 0.6 x 0.12 x 0.3 m tank (the
#     accuracy benchmark's size); front_exp_err (largest relative error of the surge front over
#     its 15 published points), height_exp_err (largest error of the residual column height
#     over its 17 points, in units of 2a), primary dam_exp_err = sqrt((front^2 + height^2) / 2);
#   slosh (fluids/sloshing.py): 1 m cube, 0.25 m deep; the first mode alone
#     (sloshing.mode_sloshing: flat water given the mode's linear-theory velocity, the tank
#     still): period_error (fitted damped period / linear theory - 1), damping_ratio (real
#     water: well under 0.01), primary slosh_err = sqrt((period_error^2 + damping_ratio^2) / 2),
#     its cost that run's; beside it the pulse of issue 17 (6 deg tilt about y and level,
#     sloshing.sloshing) with the same one-mode fit, which also sees the third mode the pulse
#     excites (a model that barely damps keeps it and the fit can lock on it).
# A setting is Pareto-best when no other of its model and case is at most as slow and at most as
# wrong (primary error) and better in one. The scene default is the scene's radius (slosh:
# the model's scene's; dam_break: a / d = 8 spacings across the column as the scene's a =
# 0.2 m, r = 0.0125 m, here r = 0.0075 m) with the scene's substeps.

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from water_tank_sim.config import make_config
from water_tank_sim.fluids import dambreak, sloshing
from water_tank_sim.fluids.names import scene_name

MODELS = ('pbf', 'clavet', 'flip')
CASES = ('dam_break', 'slosh')
SCENE = {(m, c): scene_name(c, m) for m in MODELS for c in CASES}
DAM = {'tank_size': (0.6, 0.12, 0.3), 'dam_width': 0.12}
SLOSH = {'tilt_time': 0.2}  # the tilt early: the lattice starts at rest
PRIMARY = {'dam_break': 'dam_exp_err', 'slosh': 'slosh_err'}
PRIMARY_TEXT = {'dam_break': 'dam break vs Martin & Moyce: sqrt((front^2 + height^2) / 2)',
                'slosh': ('first sloshing mode vs linear theory: sqrt((period err^2 + '
                          'damping^2) / 2)')}
PANEL_TITLE = {'dam_break': 'dam break vs Martin & Moyce 1952',
               'slosh': 'first sloshing mode vs linear theory (period, damping)'}
COLUMNS = {'dam_break': (('dam_exp_err', 'dam'), ('front_exp_err', 'front max'),
                         ('front_exp_bias', 'front bias'), ('height_exp_err', 'height max [2a]'),
                         ('height_exp_bias', 'height bias [2a]'),
                         ('side_excess', 'side walls [2a]')),
           'slosh': (('slosh_err', 'slosh'), ('period_error', 'period err'),
                     ('damping_ratio', 'damping ratio'), ('period_s', 'period [s]'),
                     ('fit_quality', 'fit R^2'), ('pulse_period_error', 'pulse period err'),
                     ('pulse_damping_ratio', 'pulse damping'),
                     ('pulse_fit_quality', 'pulse fit R^2'))}
BUDGETS = (1.0, 3.0, 10.0, 30.0, 100.0)  # [wall s per simulated s] for the pick table
MAX_SUBSTEPS = 256  # headroom for Clavet's stability floor at the finest radii


@dataclass(frozen=True)
class ResSetting:
    """One point of the resolution study: a model, a case, a radius [m] and a substep floor
    (None: the scene's)."""

    model: str
    case: str
    radius: float
    substeps: int | None = None

    @property
    def scene(self) -> str:
        return SCENE[(self.model, self.case)]

    def scene_substeps(self) -> int:
        return make_config({'scene': self.scene}).substeps

    @property
    def label(self) -> str:
        subs = self.scene_substeps() if self.substeps is None else self.substeps
        return f'r{self.radius * 1000:.3g}mm s{subs}'

    def default_radius(self) -> float:
        """The scene's radius [m]; dam_break: scaled to this study's column, the scene's
        spacings across a (0.0125 m at a = 0.2 m -> 0.0075 m at a = 0.12 m)."""
        cfg = make_config({'scene': self.scene})
        if self.case == 'dam_break':
            return cfg.radius * DAM['dam_width'] / cfg.dam_width
        return cfg.radius

    def is_default(self) -> bool:
        """The scene default: its radius (dam_break: its relative resolution) and substeps."""
        subs = self.substeps is None or self.substeps == self.scene_substeps()
        return subs and math.isclose(self.radius, self.default_radius(), rel_tol=1e-6)

    def values(self) -> dict[str, Any]:
        out: dict[str, Any] = {'max_substeps': MAX_SUBSTEPS}
        if self.substeps is not None:
            out['substeps'] = self.substeps
        out.update(DAM if self.case == 'dam_break' else SLOSH)
        return out


@dataclass
class ResRow:
    """What one setting measured."""

    setting: ResSetting
    particles: int = 0
    ticks: int = 0
    steps: int = 0
    sim_s: float = 0.0
    wall_s: float = 0.0
    errors: dict[str, float] = field(default_factory=dict)
    pareto: bool = False

    @property
    def wall_per_sim_s(self) -> float:
        return self.wall_s / self.sim_s if self.sim_s else math.nan

    @property
    def primary(self) -> float:
        return abs(self.errors.get(PRIMARY[self.setting.case], math.nan))

    @property
    def substeps_per_tick(self) -> float:
        return self.steps / self.ticks if self.ticks else math.nan


def sweep(models: tuple[str, ...], dam_radii: tuple[float, ...], slosh_radii: tuple[float, ...],
          substeps: dict[str, tuple[int | None, ...]]) -> tuple[ResSetting, ...]:
    """Every model x case x radius x substeps (per model; None = the scene's)."""
    out = []
    for model in models:
        for case, radii in (('dam_break', dam_radii), ('slosh', slosh_radii)):
            out += [ResSetting(model, case, r, s) for r in radii for s in substeps[model]]
    return tuple(out)


def run_setting(s: ResSetting, dam_duration: float | None, slosh_duration: float) -> ResRow:
    """Run one setting and collect its errors (dam_duration None: the published range)."""
    if s.case == 'dam_break':
        out = dambreak.dam_break(s.model, s.radius, dam_duration, **s.values())
    else:
        out = sloshing.mode_sloshing(s.model, s.radius, duration=slosh_duration, **s.values())
        out['slosh_err'] = math.sqrt(0.5 * (out['period_error'] ** 2
                                            + out['damping_ratio'] ** 2))
        pulse = sloshing.sloshing(s.model, s.radius, slosh_duration, **s.values())
        out.update({'pulse_' + k: pulse[k]
                    for k in ('period_error', 'damping_ratio', 'fit_quality')})
    rate = make_config({'scene': s.scene}).rate_hz
    row = ResRow(s, particles=out.pop('particles'), steps=out.pop('steps'),
                 sim_s=out.pop('sim_s'), wall_s=out.pop('wall_s'))
    row.ticks = int(round(row.sim_s * rate))
    row.errors = {k: float(v) for k, v in out.items()}
    return row


def warm_up(models: tuple[str, ...]) -> None:
    """Compile / load the kernels of both cases (tiny runs), so no timed run pays for it."""
    for model in models:
        dambreak.dam_break(model, 0.015, 0.05, **DAM)
        sim_values = {**SLOSH, 'tilt_time': 0.0}
        try:
            sloshing.sloshing(model, 0.0625, 0.3, **sim_values)
        except ValueError:  # a fit of a few ticks may not converge: only compiling matters
            pass


def pareto(points: list[tuple[float, float]]) -> list[bool]:
    """Which (cost, error) points no other point dominates (finite ones only)."""
    from benchmarks.accuracy import pareto as _pareto

    return _pareto(points)


def mark_pareto(rows: list[ResRow]) -> None:
    """Row.pareto per model and case on (wall time per simulated second, primary error)."""
    for model in MODELS:
        for case in CASES:
            cand = [r for r in rows if r.setting.model == model and r.setting.case == case]
            for r, best in zip(cand, pareto([(r.wall_per_sim_s, r.primary) for r in cand])):
                r.pareto = best


def run(settings: tuple[ResSetting, ...], dam_duration: float | None = None,
        slosh_duration: float = 3.0, echo: Callable[[str], None] = print) -> list[ResRow]:
    """Run every setting (after a warm-up) and mark the Pareto-best rows."""
    if not settings:
        return []
    warm_up(tuple(dict.fromkeys(s.model for s in settings)))
    rows = []
    for s in settings:
        try:
            row = run_setting(s, dam_duration, slosh_duration)
        except ValueError as exc:  # e.g. no sloshing mode to fit: an infinite error
            row = ResRow(s, errors={PRIMARY[s.case]: math.inf, 'error': math.nan})
            echo(f'{s.model} {s.case} {s.label}: {exc}')
        rows.append(row)
        echo(f'{s.model:6s} {s.case:9s} {s.label:16s} {row.particles:6d} p '
             f'{row.wall_per_sim_s:8.3f} s/sim-s  {PRIMARY[s.case]} = {row.primary:.3g}')
    mark_pareto(rows)
    return rows


# ------------------------------------------------------------------------------ output
CSV_KEYS = ('dam_exp_err', 'front_exp_err', 'front_exp_rms', 'front_exp_bias',
            'height_exp_err', 'height_exp_rms', 'height_exp_bias', 'side_excess',
            'slosh_err', 'period_error', 'damping_ratio', 'period_s', 'period_theory_s',
            'natural_period_s', 'amplitude_m', 'fit_quality', 'pulse_period_error',
            'pulse_damping_ratio', 'pulse_fit_quality')


def write_csv(rows: list[ResRow], path: Path) -> None:
    """One row per setting: knobs, cost, errors (empty where not measured)."""
    import csv

    head = ['model', 'case', 'setting', 'radius_m', 'particles', 'substeps_per_tick',
            'wall_s_per_sim_s', 'default', 'pareto', 'primary_error', *CSV_KEYS]
    with path.open('w', newline='') as f:
        w = csv.writer(f)
        w.writerow(head)
        for r in rows:
            s = r.setting
            w.writerow([s.model, s.case, s.label, s.radius, r.particles,
                        f'{r.substeps_per_tick:.1f}', f'{r.wall_per_sim_s:.4g}',
                        int(s.is_default()), int(r.pareto), f'{r.primary:.4g}',
                        *('' if k not in r.errors else f'{r.errors[k]:.4g}'
                          for k in CSV_KEYS)])


# printed with their sign
SIGNED = ('front_exp_bias', 'height_exp_bias', 'period_error', 'pulse_period_error')


def _fmt(x: float | None, signed: bool = False) -> str:
    if x is None or not math.isfinite(x):
        return '-' if x is None or math.isnan(x) else 'inf'
    return f'{x:+.3f}' if signed else f'{x:.3f}'


def table(rows: list[ResRow], model: str, case: str) -> str:
    """Markdown table of one model and case (**bold** Pareto-best, (default) scene default)."""
    keys = COLUMNS[case]
    head = ['setting', 'particles', 'substeps/tick', 'wall s per sim s', *(t for _, t in keys)]
    lines = ['| ' + ' | '.join(head) + ' |', '|' + '---|' * len(head)]
    for r in rows:
        s = r.setting
        if s.model != model or s.case != case:
            continue
        name = s.label + (' (default)' if s.is_default() else '')
        name = f'**{name}**' if r.pareto else name
        cells = [name, str(r.particles), f'{r.substeps_per_tick:.1f}',
                 f'{r.wall_per_sim_s:.3f}', *(_fmt(r.errors.get(k), k in SIGNED) for k, _ in keys)]
        lines.append('| ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines)


def picks(rows: list[ResRow]) -> str:
    """For each budget (wall s per simulated s): the most accurate setting within it."""
    groups = [(m, c) for m in MODELS for c in CASES
              if any(r.setting.model == m and r.setting.case == c for r in rows)]
    head = ['budget [wall s per sim s]'] + [f'{m} {c}' for m, c in groups]
    lines = ['| ' + ' | '.join(head) + ' |', '|' + '---|' * len(head)]
    for b in BUDGETS:
        cells = [f'<= {b:g}']
        for m, c in groups:
            fit = [r for r in rows if r.setting.model == m and r.setting.case == c
                   and r.wall_per_sim_s <= b and math.isfinite(r.primary)]
            best = min(fit, key=lambda r: r.primary) if fit else None
            cells.append('-' if best is None else
                         f'{best.setting.label} ({best.particles} p): {best.primary:.3f}')
        lines.append('| ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines)


# Issue 17's targets, read at each model's scene default: (case, error key, what). The
# sloshing limits depend on the size (target_limit); WHY_NOT (per key, or per model and key)
# says why where one is not met.
TARGETS = (('dam_break', 'front_exp_err', 'front max'),
           ('dam_break', 'height_exp_err', 'height max [2a]'),
           ('slosh', 'period_error', 'first-mode period err'),
           ('slosh', 'damping_ratio', 'first-mode damping'))
WHY_NOT = {
    'front_exp_err': ('every model\'s front moves further ahead of the experiment as the '
                      'particles get finer (the resolution rows): inviscid water on free-slip '
                      'walls, released at once (no floor friction, no release time, both of '
                      'which slow a real front); coarse columns come closer by under-resolving '
                      'the tip'),
    ('pbf', 'height_exp_err'): ('XSPH drains pbf\'s column slower (docs/decisions.md, PBF '
                                'candidates)'),
    ('pbf', 'damping_ratio'): 'pbf\'s position-level projection damps the wave',
    ('clavet', 'damping_ratio'): 'clavet\'s density relaxation damps the wave',
    ('flip', 'period_error'): ('flip\'s period is up to 2.3 % long where the still surface '
                               'lies through its cell centres (docs/decisions.md)'),
}


OFF_PARETO = ('against the experiment a coarser dam-break column is cheaper and closer (its '
              'front comes closer by under-resolving the tip); the scene keeps a / d = 8 '
              'spacings across the column so that the column and its surge are resolved')


def target_limit(case: str, key: str, particles: int) -> float | None:
    """Issue 17's limit on ``key`` for a run of ``particles`` (None: no target at that size).
    Dam break: front 8 %, height 0.1 of 2a at every resolution. Sloshing: at ~16k the period
    within 2 % and damping <= 0.02; at ~2k damping <= 0.05 (no period target)."""
    if case == 'dam_break':
        return {'front_exp_err': 0.08, 'height_exp_err': 0.10}[key]
    fine = particles >= 10_000
    if key == 'period_error':
        return 0.02 if fine else None
    return 0.02 if fine else 0.05


def targets(rows: list[ResRow]) -> str:
    """Markdown table: issue 17's targets at each model's scene default, met or not, and why."""
    lines = ['| model | case | default | measure | measured | target | met |',
             '|---|---|---|---|---|---|---|']
    why: list[str] = []
    for r in rows:
        s = r.setting
        if not s.is_default():
            continue
        for case, key, text in TARGETS:
            limit = target_limit(case, key, r.particles)
            if case != s.case or limit is None or key not in r.errors:
                continue
            value = abs(r.errors[key])
            met = value <= limit
            lines.append(f'| {s.model} | {case} | {s.label} ({r.particles} p) | {text} | '
                         f'{value:.3f} | {limit:g} | {"yes" if met else "no"} |')
            reason = WHY_NOT.get((s.model, key))
            line = (f'{s.model} {text}: {reason}' if reason
                    else f'{text}: {WHY_NOT.get(key, "see its rows")}')
            if not met and line not in why:
                why.append(line)
    off = [f'{r.setting.model} {r.setting.case}' for r in rows
           if r.setting.is_default() and not r.pareto]
    if off:
        why.append(f'the defaults are Pareto-best except {", ".join(off)}: '
                   f'{OFF_PARETO}')
    return '\n'.join(lines + [''] + [f'- Not met: {w}.' for w in why])


def markdown(rows: list[ResRow], png: str | None) -> str:
    """The resolution section of the accuracy report."""
    if not rows:
        return ''
    out = ['## Resolution: error against run time, against experiment and theory', '',
           ('Particle radius and substep floor swept per model (CFL rule on); errors against '
            'Martin & Moyce (1952) and linear wave theory, not against a finer run; one run '
            'per setting. **Bold**: Pareto-best within model and case on (wall time, primary '
            'error); (default): the scene default (dam_break at its relative resolution, '
            'a / d = 8).'), '']
    if png:
        out += [f'![resolution: error against run time]({png})', '']
    out += ['Which setting to pick for a budget (the most accurate within it; primary error):',
            '', picks(rows), '',
            "Issue 17's targets at the scene defaults (|error|):", '', targets(rows), '']
    for model in MODELS:
        for case in CASES:
            if not any(r.setting.model == model and r.setting.case == case for r in rows):
                continue
            out += [f'### {model} {case}', '', f'Primary error: {PRIMARY_TEXT[case]}.', '',
                    table(rows, model, case), '']
    out += [LEGEND, '']
    return '\n'.join(out)


LEGEND = """\
- *dam break* (a = 0.12 m, 0.6 x 0.12 x 0.3 m tank, from the scene's lattice): *front max* the
  largest |Z_run / Z_exp - 1| over Martin & Moyce's 15 surge-front points (T = t sqrt(2 g / a)
  <= 3.33), *front bias* its mean (> 0: ahead); *height max* the largest |H_run - H_exp| over
  their 17 residual-column points (T' = t sqrt(g / a) <= 7.4), in units of the initial height
  2a, *height bias* its mean (> 0: too tall). Front and height are medians over strips across
  the tank width; *side walls* the largest excess of the side strips' column over the median,
  in units of 2a, while the column stands. Targets (issue 17): front 8 %, height 0.1.
- *sloshing* (1 m cube, 0.25 m deep, the tank still): the first mode alone, the flat water
  given the mode's linear-theory velocity (surface amplitude 0.01 m); the water's centre of
  mass x(t) fitted with a damped cosine from t = 0; *period err* the fitted damped period over
  linear theory (omega^2 = g k tanh(k h), k = pi / L: 1.398 s) - 1; *damping ratio* the fitted
  zeta (water in a 1 m tank: well under 0.01); *fit R^2* 1 - residual over signal variance.
  Targets (issue 17): period 2 %, damping 0.02 at ~16k particles, 0.05 at ~2k. *pulse ...*:
  the same fit of issue 17's tilt-and-level pulse (6 deg about y for 0.25 s, then level; fitted
  from the moment the tank is level), which also excites the third mode: where a model keeps
  it (flip) the one-mode fit measures the mix (low R^2) and can lock on it; not part of the
  primary error or the wall time."""


# ------------------------------------------------------------------------------ plot
PANEL = (430, 330)
MARGIN = (62, 18, 28, 44)


def plot(rows: list[ResRow], path: Path) -> bool:
    """Log-log primary error against wall time per simulated second, one panel per model and
    case (PNG); False (nothing written) without Pillow."""
    try:
        from PIL import Image, ImageDraw, ImageFont
    except ImportError:
        return False
    groups = [(m, c) for c in CASES for m in MODELS
              if any(r.setting.model == m and r.setting.case == c for r in rows)]
    if not groups:
        return False
    cols = min(2, len(groups))
    nrows = math.ceil(len(groups) / cols)
    img = Image.new('RGB', (PANEL[0] * cols, PANEL[1] * nrows + 22), 'white')
    draw = ImageDraw.Draw(img)
    try:
        font = ImageFont.load_default(size=11)
    except TypeError:  # Pillow < 10.1
        font = ImageFont.load_default()
    for k, (m, c) in enumerate(groups):
        sel = [r for r in rows if r.setting.model == m and r.setting.case == c]
        _panel(draw, font, sel, f'{m}: {PANEL_TITLE[c]}',
               (k % cols) * PANEL[0], (k // cols) * PANEL[1])
    legend = ('label: particles / mean substeps per tick   filled: Pareto-best   '
              'ring: scene default   '
              'green line: Pareto front   colour: substep floor (blue: scene, red: finer)')
    draw.text((MARGIN[0], PANEL[1] * nrows + 4), legend, fill=(0, 0, 0), font=font)
    img.save(path, optimize=True)
    return True


def _decades(lo: float, hi: float) -> tuple[float, float]:
    a, b = math.floor(math.log10(lo)), math.ceil(math.log10(hi))
    return float(a), float(max(b, a + 1))


def _panel(draw: Any, font: Any, rows: list[ResRow], title: str, x0: int, y0: int) -> None:
    w, h = PANEL
    left, right, top, bottom = MARGIN
    draw.text((x0 + left, y0 + 6), title, fill=(0, 0, 0), font=font)
    pts = [(r.wall_per_sim_s, max(r.primary, 1e-6), r) for r in rows
           if math.isfinite(r.wall_per_sim_s) and math.isfinite(r.primary) and r.sim_s > 0]
    if not pts:
        return
    xa, xb = _decades(min(p[0] for p in pts), max(p[0] for p in pts))
    ya, yb = _decades(min(p[1] for p in pts), max(p[1] for p in pts))

    def px(c: float, e: float) -> tuple[float, float]:
        u = (math.log10(c) - xa) / (xb - xa)
        v = (math.log10(e) - ya) / (yb - ya)
        return x0 + left + u * (w - left - right), y0 + top + (1 - v) * (h - top - bottom)

    box = (x0 + left, y0 + top, x0 + w - right, y0 + h - bottom)
    draw.rectangle(box, outline=(0, 0, 0))
    for d in range(int(xa), int(xb) + 1):
        x, _ = px(10.0 ** d, 10.0 ** ya)
        draw.line([(x, box[1]), (x, box[3])], fill=(225, 225, 225))
        draw.text((x - 12, box[3] + 4), f'1e{d}', fill=(0, 0, 0), font=font)
    for d in range(int(ya), int(yb) + 1):
        _, y = px(10.0 ** xa, 10.0 ** d)
        draw.line([(box[0], y), (box[2], y)], fill=(225, 225, 225))
        draw.text((box[0] - 34, y - 6), f'1e{d}', fill=(0, 0, 0), font=font)
    draw.text((x0 + left + 60, y0 + h - 18), 'wall time per simulated second [s]',
              fill=(0, 0, 0), font=font)
    front, low = [], math.inf
    for p in sorted((p for p in pts if p[2].pareto), key=lambda p: p[0]):
        if p[1] < low:
            front.append(p)
            low = p[1]
    if len(front) > 1:
        draw.line([px(c, e) for c, e, _ in front], fill=(44, 160, 44), width=2)
    for c, e, r in pts:
        x, y = px(c, e)
        col = (31, 119, 180) if r.setting.substeps is None else (214, 39, 40)
        draw.ellipse((x - 4, y - 4, x + 4, y + 4), outline=col, fill=col if r.pareto else None)
        if r.setting.is_default():
            draw.ellipse((x - 8, y - 8, x + 8, y + 8), outline=(0, 0, 0), width=2)
        draw.text((x + 6, y - 12), f'{r.particles}/{r.substeps_per_tick:.0f}', fill=(0, 0, 0),
                  font=font)


def write(rows: list[ResRow], out: Path, made_by: str = '') -> dict[str, Path]:
    """resolution.csv, resolution.png (with Pillow) and resolution.md into ``out``.

    Args:
        made_by: a first paragraph for resolution.md (the command, its run time).
    """
    out.mkdir(parents=True, exist_ok=True)
    paths = {'resolution_csv': out / 'resolution.csv', 'resolution_png': out / 'resolution.png',
             'resolution_md': out / 'resolution.md'}
    write_csv(rows, paths['resolution_csv'])
    if not plot(rows, paths['resolution_png']):
        del paths['resolution_png']
    png = 'resolution.png' if 'resolution_png' in paths else None
    text = markdown(rows, png).replace('## Resolution', '# Resolution', 1)
    head, _, rest = text.partition('\n\n')
    paths['resolution_md'].write_text(f'{head}\n\n{made_by}\n\n{rest}' if made_by else text)
    return paths

