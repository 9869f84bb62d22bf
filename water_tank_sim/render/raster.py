"""The rasteriser: shaded spheres at true size and depth-tested wireframe lines, in Numba."""

# Spheres are drawn as impostors: every pixel inside a particle's projected disc gets the
# depth and normal of the sphere surface there, so a z-buffer resolves overlaps exactly as
# for real spheres (no sorting), and Blinn-Phong shading, looked up in a table precomputed per
# Style (no pow or sqrt per pixel), makes the balls look round. Lines are
# sampled every half pixel along the 3-D segment (exact under perspective), tested against
# the particles' z-buffer, and blended with an anti-aliased coverage mask.

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numba
import numpy as np

import msg_adapters as ma

from .camera import Camera

MIN_RADIUS_PX = 0.75  # a particle smaller than this still covers the pixel it falls in


@dataclass(frozen=True)
class Style:
    """How a picture looks.

    Attributes:
        background_top, background_bottom: RGB 0..255 of the vertical background gradient.
        edge_rgb: RGB of the tank wireframe; edge_width: its width [px].
        light: (3,) direction towards the light in camera coordinates (right, up, forward).
        ambient, diffuse, specular: shading weights; shininess: Blinn-Phong exponent.
        fog: how much the farthest particle fades towards the background (0..1).
    """

    background_top: tuple[int, int, int] = (250, 250, 252)
    background_bottom: tuple[int, int, int] = (222, 226, 234)
    edge_rgb: tuple[int, int, int] = (35, 38, 46)
    edge_width: float = 1.6
    light: tuple[float, float, float] = (-0.45, 0.6, -0.65)
    ambient: float = 0.38
    diffuse: float = 0.62
    specular: float = 0.28
    shininess: float = 28.0
    fog: float = 0.22


SHADE_TABLE = 97  # samples per axis of the precomputed sphere shading (odd: one at the centre)


class View(NamedTuple):
    """A Camera as the kernels read it: eye (3,) [m, world], rotation (3, 3) world -> camera,
    focal [px] (> 0: perspective) or scale [px/m] (orthographic), image centre cx, cy [px]."""

    eye: np.ndarray
    rotation: np.ndarray
    focal: float
    scale: float
    cx: float
    cy: float


class Projected(NamedTuple):
    """Projected points: u, v [px], depth [m] along the view, k [px/m] at that depth."""

    u: np.ndarray
    v: np.ndarray
    depth: np.ndarray
    k: np.ndarray


class Discs(NamedTuple):
    """Sphere impostors to draw: u, v [px], depth [m], rad_px [px], rad_m [m], rgb (N, 3)
    uint8."""

    u: np.ndarray
    v: np.ndarray
    depth: np.ndarray
    rad_px: np.ndarray
    rad_m: np.ndarray
    rgb: np.ndarray


@numba.njit(cache=True)
def _project(pts, view, out):  # pragma: no cover
    """Camera.project in one pass (numpy's small matmul is slow on a busy machine).

    view: View (the camera); out: Projected, written."""
    eye = view.eye
    rot = view.rotation
    focal = view.focal
    scale = view.scale
    cx = view.cx
    cy = view.cy
    u = out.u
    v = out.v
    depth = out.depth
    k = out.k
    for i in range(pts.shape[0]):
        px = pts[i, 0] - eye[0]
        py = pts[i, 1] - eye[1]
        pz = pts[i, 2] - eye[2]
        x = rot[0, 0] * px + rot[0, 1] * py + rot[0, 2] * pz
        y = rot[1, 0] * px + rot[1, 1] * py + rot[1, 2] * pz
        z = rot[2, 0] * px + rot[2, 1] * py + rot[2, 2] * pz
        depth[i] = z
        if focal > 0.0:
            s = focal / z if z > 1e-9 else 0.0
        else:
            s = scale
        k[i] = s
        u[i] = cx + x * s
        v[i] = cy - y * s


@numba.njit(cache=True)
def _splat_spheres(discs, table, fog_rgb, fog, img, zbuf):  # pragma: no cover - compiled
    """Draw shaded sphere impostors (Discs) into img (H, W, 3) uint8 with the z-buffer zbuf
    (H, W).

    table (T, T, 3): per normalised disc offset (x right, y down, both -1..1): the sphere's
    depth offset nz (0..1; < 0 outside the disc), the diffuse factor and the specular term.
    """
    u = discs.u
    v = discs.v
    depth = discs.depth
    rad_px = discs.rad_px
    rad_m = discs.rad_m
    rgb = discs.rgb
    height, width = zbuf.shape
    n = u.shape[0]
    tsize = table.shape[0]
    half_t = 0.5 * (tsize - 1)
    near = np.inf
    far = -np.inf
    for i in range(n):
        if depth[i] > 0.0:
            near = min(near, depth[i])
            far = max(far, depth[i])
    span = far - near if far > near else 1.0
    for i in range(n):
        d0 = depth[i]
        if not d0 > 0.0:
            continue
        r = max(rad_px[i], MIN_RADIUS_PX)
        cx = u[i]
        cy = v[i]
        x0 = max(int(np.floor(cx - r)), 0)
        x1 = min(int(np.ceil(cx + r)), width - 1)
        y0 = max(int(np.floor(cy - r)), 0)
        y1 = min(int(np.ceil(cy + r)), height - 1)
        if x0 > x1 or y0 > y1:
            continue
        r2 = r * r
        inv_r = 1.0 / r
        f = fog * min(max((d0 - near) / span, 0.0), 1.0)
        cr = rgb[i, 0] * (1.0 - f) + fog_rgb[0] * f
        cg = rgb[i, 1] * (1.0 - f) + fog_rgb[1] * f
        cb = rgb[i, 2] * (1.0 - f) + fog_rgb[2] * f
        rm = rad_m[i]
        for y in range(y0, y1 + 1):
            dy = y + 0.5 - cy
            rest = r2 - dy * dy
            if rest < 0.0:
                continue
            # pixel centres x + 0.5 within the disc's chord on this row
            chord = np.sqrt(rest)
            xa = max(int(np.ceil(cx - chord - 0.5)), x0)
            xb = min(int(np.floor(cx + chord - 0.5)), x1)
            ty = int((dy * inv_r + 1.0) * half_t + 0.5)
            if ty < 0:
                ty = 0
            elif ty >= tsize:
                ty = tsize - 1
            for x in range(xa, xb + 1):
                dx = x + 0.5 - cx
                tx = int((dx * inv_r + 1.0) * half_t + 0.5)
                if tx < 0:
                    tx = 0
                elif tx >= tsize:
                    tx = tsize - 1
                nz = table[ty, tx, 0]
                if nz < 0.0:
                    nz = 0.0
                z = d0 - nz * rm
                if z >= zbuf[y, x]:
                    continue
                zbuf[y, x] = z
                lam = table[ty, tx, 1]
                spec = table[ty, tx, 2]
                img[y, x, 0] = min(cr * lam + spec, 255.0)
                img[y, x, 1] = min(cg * lam + spec, 255.0)
                img[y, x, 2] = min(cb * lam + spec, 255.0)


def shading_table(style: Style, size: int = SHADE_TABLE) -> np.ndarray:
    """(size, size, 3) sphere depth offset, diffuse factor and specular term (Blinn-Phong).

    Indexed by the normalised offset from the disc centre (x right, y down, -1..1); the normal
    there, in camera coordinates, is (x, -y, -nz) with nz = sqrt(1 - x^2 - y^2).
    """
    g = np.linspace(-1.0, 1.0, size)
    x = g[None, :]
    y = g[:, None]
    rr = x * x + y * y
    nz = np.sqrt(np.clip(1.0 - rr, 0.0, None))
    light = np.asarray(style.light, dtype=np.float64)
    light = light / np.linalg.norm(light)
    half = light + np.array([0.0, 0.0, -1.0])  # towards the light + towards the viewer
    half = half / np.linalg.norm(half)
    ndl = x * light[0] - y * light[1] - nz * light[2]
    ndh = x * half[0] - y * half[1] - nz * half[2]
    lam = style.ambient + style.diffuse * np.clip(ndl, 0.0, None)
    spec = np.where((ndl > 0) & (ndh > 0),
                    style.specular * 255.0 * np.clip(ndh, 0.0, None) ** style.shininess, 0.0)
    table = np.stack([np.where(rr <= 1.0, nz, -1.0), lam, spec], axis=-1)
    return np.ascontiguousarray(table)


@numba.njit(cache=True)
def _line_coverage(u, v, depth, half_width, bias, zbuf, cov):  # pragma: no cover - compiled
    """Anti-aliased coverage (H, W) of line samples not hidden behind the z-buffer."""
    height, width = zbuf.shape
    reach = half_width + 1.0
    for i in range(u.shape[0]):
        d = depth[i]
        if not d > 0.0:
            continue
        cx = u[i]
        cy = v[i]
        x0 = max(int(np.floor(cx - reach)), 0)
        x1 = min(int(np.ceil(cx + reach)), width - 1)
        y0 = max(int(np.floor(cy - reach)), 0)
        y1 = min(int(np.ceil(cy + reach)), height - 1)
        for y in range(y0, y1 + 1):
            dy = y + 0.5 - cy
            for x in range(x0, x1 + 1):
                dx = x + 0.5 - cx
                a = half_width + 0.5 - np.sqrt(dx * dx + dy * dy)
                if a <= 0.0 or d - bias >= zbuf[y, x]:
                    continue
                if a > 1.0:
                    a = 1.0
                if a > cov[y, x]:
                    cov[y, x] = a


def background(width: int, height: int, style: Style) -> np.ndarray:
    """(H, W, 3) uint8 vertical gradient from style.background_top to background_bottom."""
    t = np.linspace(0.0, 1.0, height)[:, None]
    top = np.asarray(style.background_top, dtype=np.float64)
    bottom = np.asarray(style.background_bottom, dtype=np.float64)
    col = np.rint(top * (1.0 - t) + bottom * t).astype(np.uint8)
    return np.repeat(col[:, None, :], width, axis=1)


def draw_spheres(camera: Camera, pos: np.ndarray, radius: np.ndarray, rgb: np.ndarray,
                 img: np.ndarray, zbuf: np.ndarray, style: Style) -> None:
    """Draw particles as shaded spheres of their true size.

    Args:
        camera: the camera.
        pos: (N, 3) centres [m, world frame].
        radius: (N,) radii [m].
        rgb: (N, 3) uint8 base colours.
        img: (H, W, 3) uint8 image, drawn into.
        zbuf: (H, W) float64 depth buffer [m], drawn into (np.inf where empty).
        style: shading.
    """
    if len(pos) == 0:
        return
    u, v, depth, k = project(camera, pos)
    rad_m = np.ascontiguousarray(radius, dtype=np.float64)
    fog_rgb = np.asarray(style.background_bottom, dtype=np.float64)
    discs = Discs(u, v, depth, rad_m * k, rad_m, np.ascontiguousarray(rgb, dtype=np.uint8))
    _splat_spheres(discs, _table(style), fog_rgb, float(style.fog), img, zbuf)


_TABLES: dict[Style, np.ndarray] = {}


def _table(style: Style) -> np.ndarray:
    table = _TABLES.get(style)
    if table is None:
        table = _TABLES[style] = shading_table(style)
    return table


def project(camera: Camera, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                     np.ndarray]:
    """Camera.project, compiled (same results): u, v [px], depth [m], px_per_m [px/m]."""
    pts = np.ascontiguousarray(pts, dtype=np.float64).reshape(-1, 3)
    n = len(pts)
    out = Projected(*(np.empty(n) for _ in range(4)))
    cx, cy = camera.center
    view = View(np.ascontiguousarray(camera.eye, dtype=np.float64),
                np.ascontiguousarray(camera.rotation, dtype=np.float64), float(camera.focal),
                float(camera.scale), float(cx), float(cy))
    _project(pts, view, out)
    return out.u, out.v, out.depth, out.k


def draw_segments(camera: Camera, segments: np.ndarray, img: np.ndarray, zbuf: np.ndarray,
                  style: Style, rgb: tuple[int, int, int] | None = None,
                  width: float | None = None) -> None:
    """Draw 3-D line segments, hidden where a particle is in front of them.

    Args:
        camera: the camera.
        segments: (S, 2, 3) end points [m, world frame].
        img: (H, W, 3) uint8 image, drawn into.
        zbuf: (H, W) depth buffer of what is already drawn [m] (not changed).
        style: line colour and width defaults.
        rgb: line colour (default style.edge_rgb).
        width: line width [px] (default style.edge_width).
    """
    seg = np.asarray(segments, dtype=np.float64).reshape(-1, 2, 3)
    if len(seg) == 0:
        return
    u, v, _, _ = project(camera, seg.reshape(-1, 3))
    lengths = np.hypot(u[1::2] - u[::2], v[1::2] - v[::2])
    lengths = np.where(np.isfinite(lengths), lengths, 0.0)
    counts = np.minimum(np.ceil(lengths * 2.0).astype(np.int64) + 2, 100000)
    t = np.concatenate([np.linspace(0.0, 1.0, c) for c in counts])
    owner = np.repeat(np.arange(len(seg)), counts)
    pts = seg[owner, 0] + t[:, None] * (seg[owner, 1] - seg[owner, 0])
    su, sv, sdepth, _ = project(camera, pts)
    cov = np.zeros(zbuf.shape, dtype=np.float64)
    half_width = 0.5 * (style.edge_width if width is None else width)
    _line_coverage(su, sv, sdepth, half_width, 1e-4, zbuf, cov)
    colour = np.asarray(style.edge_rgb if rgb is None else rgb, dtype=np.float64)
    mask = cov > 0.0
    a = cov[mask][:, None]
    img[mask] = np.rint(img[mask] * (1.0 - a) + colour * a).astype(np.uint8)


def depth_colors(camera: Camera, pos: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 colours by distance from the camera: near yellow, far dark (viridis)."""
    if len(pos) == 0:
        return np.zeros((0, 3), dtype=np.uint8)
    depth = project(camera, pos)[2]
    lo, hi = float(depth.min()), float(depth.max())
    return ma.colormap(hi - depth, 0.0, max(hi - lo, 1e-9), 'viridis')


def height_colors(pos: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 water blues by depth below the highest particle [world z]: light at the
    surface, dark at the bottom (the map's near-white end is skipped: the background is light).
    """
    if len(pos) == 0:
        return np.zeros((0, 3), dtype=np.uint8)
    z = pos[:, 2]
    span = max(float(z.max() - z.min()), 1e-9)
    return ma.colormap(0.3 + 0.7 * (z.max() - z) / span, 0.0, 1.0, 'blues')


def downsample(img: np.ndarray, factor: int) -> np.ndarray:
    """Average factor x factor pixel blocks (supersampling anti-aliasing)."""
    if factor <= 1:
        return img
    h, w = img.shape[0] // factor, img.shape[1] // factor
    blocks = img[:h * factor, :w * factor].reshape(h, factor, w, factor, 3).astype(np.float32)
    return np.rint(blocks.mean(axis=(1, 3))).astype(np.uint8)


__all__ = ['MIN_RADIUS_PX', 'SHADE_TABLE', 'Style', 'background', 'depth_colors', 'downsample',
           'draw_segments', 'draw_spheres', 'height_colors', 'project', 'shading_table']
