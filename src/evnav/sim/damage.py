"""Damage in the as-built surface: defects placed on the model, random populations, and the as-built
mesh refined around them and displaced by their shapes (:mod:`evnav.sim.defects`).

Only the as-built surface the laser sees is damaged, never the shape model the navigator knows.

- **Placement.** A defect's centre is the closest point of the model to the point given (at most
  0.5 m away); its normal is that face's outward normal. Its footprint must lie on one smooth
  surface: sampled over the footprint, the model stays within ``max(1 mm, 0.1 × radius)`` of the
  tangent plane and turns less than 30° (a crater cannot sit across a handrail foot or a bolt).
  Footprints (the circles that hold them) may not overlap.
- **Populations.** Poisson in number (density × the model's surface area inside the box, restricted
  to faces whose normals lie in a cone), uniform over that surface; diameters from the power law
  ``N(>D) ∝ D^-α`` on ``[D_min, D_max]`` (the cumulative form in which impact fluxes are quoted;
  Grün et al. 1985, Icarus 62), drawn by inverting its CDF
  ``F(D) = (D_min^-α - D^-α) / (D_min^-α - D_max^-α)``; depth = diameter × U(depth_ratio). Sizes are
  drawn first and each keeps its size while positions are redrawn until it fits (largest first), so
  the rule against overlaps does not bend the size distribution.
- **The mesh.** The as-built mesh is refined by longest-edge bisection (:mod:`evnav.geometry.refine`)
  only where a footprint (plus two edge lengths) lies, to ``smallest dimension / vertices_across``,
  and along the outline of a hole or missing panel to ``step_edge_m``; the new faces are estimated
  first and refused past a limit. Every vertex inside a footprint then moves along the defect's
  normal by its profile (after the smooth as-built deviation, which the mesh already carries: the
  profile is measured from the as-built surface at the centre); a hole's faces are removed. Vertices
  outside the footprints keep their index and position exactly.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from evnav.config import ConfigError, DamageConfig
from evnav.geometry.refine import RefinementTooLarge, refine_local
from evnav.geometry.region import region_faces
from evnav.geometry.shape import ShapeModel
from evnav.sim.defects import RIM_FRAC, STEPPED, Defect, tangent_axis

MAX_CENTRE_OFFSET_M = 0.5
MAX_DEFECTS = 100_000
BYTES_PER_FACE = 250  # ShapeModel (arrays, trimesh, Open3D BVH), measured on a 2-million-face plate
SUPPORT_COS = math.cos(math.radians(30.0))
PLACE_TRIES = 200  # candidate positions per population defect
HOLE_LOOK_M = 1.0  # a hole's depth is the structure below within this distance, else inf
_AREA_SAMPLES = 20000
TRUTH_COLUMNS = ("id", "kind", "source", "x_T_m", "y_T_m", "z_T_m", "size_mm", "width_mm", "depth_mm",
                 "normal_x_T", "normal_y_T", "normal_z_T", "axis_x_T", "axis_y_T", "axis_z_T")


@dataclass(frozen=True)
class Population:
    """A random population (SI units; see the module docstring). ``cone_rad`` about ``normal_T``
    (None: every face); ``depth_ratio`` (low, high); ``source`` names the config entry."""

    kind: str
    box_min_T: np.ndarray
    box_max_T: np.ndarray
    normal_T: np.ndarray | None
    cone_rad: float
    density_per_m2: float
    d_min_m: float
    d_max_m: float
    exponent: float
    depth_ratio: tuple[float, float]
    seed: int | np.random.SeedSequence
    source: str = ""


# ---- placement -------------------------------------------------------------------------------------
def _tol(radius_m: float) -> float:
    return max(1e-3, 0.1 * radius_m)


def support_problem(model: ShapeModel, d: Defect) -> str | None:
    """Why ``d``'s footprint does not lie on one smooth surface of ``model``, or None if it does."""
    R = d.radius_m
    s = min(0.25 * R, 5e-3)
    g = np.arange(-R, R + 0.5 * s, s)
    U, V = (a.ravel() for a in np.meshgrid(g, g))
    ang = np.linspace(0.0, 2.0 * np.pi, 32, endpoint=False)
    U, V = np.concatenate([U, 0.999 * R * np.cos(ang)]), np.concatenate([V, 0.999 * R * np.sin(ang)])
    keep = d.outline_distance(U, V) <= 0.0
    pts = d.centre_T + U[keep, None] * d.axis_T + V[keep, None] * d.cross_T
    _, normals, dist = model.closest(pts)
    off, turn = float(dist.max()), float(np.min(normals @ d.normal_T))
    tol = _tol(R)
    if off > tol or turn < SUPPORT_COS:
        return (f"its footprint ({2e3 * R:.1f} mm across) does not lie on one smooth surface: the model leaves its "
                f"tangent plane by {off * 1e3:.1f} mm (at most {tol * 1e3:.1f}) and turns "
                f"{math.degrees(math.acos(max(-1.0, min(1.0, turn)))):.0f} deg (at most 30) within it")
    return None


def place_defect(model: ShapeModel, kind: str, centre_T, size_m: float, width_m: float, depth_m: float,
                 axis_T=None, rim_frac: float = RIM_FRAC, source: str = "defect") -> Defect:
    """A :class:`Defect` centred at the model point closest to ``centre_T`` [m], on the model's normal
    there. Raises :class:`ConfigError` naming ``source`` for a centre more than 0.5 m from the model,
    an axis along the normal or a footprint that does not lie on one surface."""
    cp, n, dist = model.closest(np.asarray(centre_T, dtype=float)[None])
    if dist[0] > MAX_CENTRE_OFFSET_M:
        raise ConfigError(f"{source}.centre_T: {list(centre_T)} is {dist[0]:.3f} m from the nearest surface of the "
                          f"model (at most {MAX_CENTRE_OFFSET_M} m)")
    axis = tangent_axis(n[0], axis_T)
    if axis is None:
        raise ConfigError(f"{source}.axis_T: {list(axis_T)} lies along the surface normal {np.round(n[0], 3).tolist()}")
    d = Defect(kind, cp[0], n[0], axis, float(size_m), float(width_m), float(depth_m), source=source,
               rim_frac=float(rim_frac))
    problem = support_problem(model, d)
    if problem:
        raise ConfigError(f"{source}: {problem}")
    return d


def check_overlaps(defects: list[Defect]) -> None:
    """Raise :class:`ConfigError` naming the first pair of defects whose footprint circles overlap."""
    if len(defects) < 2:
        return
    c = np.array([d.centre_T for d in defects])
    r = np.array([d.radius_m for d in defects])
    for i, j in sorted(cKDTree(c).query_pairs(2.0 * r.max()), key=lambda p: (max(p), min(p))):
        gap = float(np.linalg.norm(c[i] - c[j]))
        if gap < r[i] + r[j]:
            a, b = sorted((i, j))
            raise ConfigError(f"{defects[b].source}: overlaps {defects[a].source} (centres {gap * 1e3:.1f} mm apart, "
                              f"footprints reach {r[b] * 1e3:.1f} + {r[a] * 1e3:.1f} mm)")


# ---- populations -------------------------------------------------------------------------------------
def power_law_cdf(D, d_min: float, d_max: float, exponent: float) -> np.ndarray:
    """CDF of the diameter under ``N(>D) ∝ D^-exponent`` truncated to ``[d_min, d_max]``."""
    a, b = d_min ** -exponent, d_max ** -exponent
    return np.clip((a - np.asarray(D, dtype=float) ** -exponent) / (a - b), 0.0, 1.0)


def power_law_sample(rng: np.random.Generator, n: int, d_min: float, d_max: float, exponent: float) -> np.ndarray:
    """``n`` diameters by inverting :func:`power_law_cdf`."""
    a, b = d_min ** -exponent, d_max ** -exponent
    return (a - rng.random(n) * (a - b)) ** (-1.0 / exponent)


class _Region:
    """The model's surface inside a population's box and cone, sampled uniformly by area."""

    def __init__(self, model: ShapeModel, pop: Population, rng: np.random.Generator):
        self.ids = region_faces(model, pop.box_min_T, pop.box_max_T, pop.normal_T, math.degrees(pop.cone_rad))
        self.model, self.pop, self.rng = model, pop, rng
        area = model.face_areas_m2[self.ids]
        self.p = area / area.sum() if len(self.ids) else area
        pts, _ = self.draw(_AREA_SAMPLES) if len(self.ids) else (np.zeros((0, 3)), None)
        self.area_m2 = float(area.sum()) * (float(self.inside(pts).mean()) if len(pts) else 0.0)

    def inside(self, pts: np.ndarray) -> np.ndarray:
        return ((pts >= self.pop.box_min_T) & (pts <= self.pop.box_max_T)).all(axis=1)

    def draw(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """``k`` points uniform over the candidate faces (not yet cut to the box) and their faces."""
        f = self.rng.choice(self.ids, size=k, p=self.p)
        r1, r2 = self.rng.random((2, k))
        s = np.sqrt(r1)  # uniform in a triangle (Osada et al. 2002, eq. 1)
        tri = self.model.vertices_T[self.model.faces[f]]
        pts = (1.0 - s)[:, None] * tri[:, 0] + (s * (1.0 - r2))[:, None] * tri[:, 1] + (s * r2)[:, None] * tri[:, 2]
        return pts, f


def population_draw(model: ShapeModel, pop: Population) -> tuple[_Region, np.ndarray, np.ndarray]:
    """The region, and the diameters [m] and depths [m] (negative: heights) of a population's defects."""
    rng = np.random.default_rng(pop.seed)
    region = _Region(model, pop, rng)
    if region.area_m2 <= 0.0:
        raise ConfigError(f"{pop.source}: the box {pop.box_min_T.tolist()} - {pop.box_max_T.tolist()} (and normal cone) "
                          f"selects no surface of the model")
    lam = pop.density_per_m2 * region.area_m2
    if lam > MAX_DEFECTS:
        raise ConfigError(f"{pop.source}.density_per_m2: {pop.density_per_m2:g} per m2 over the region's "
                          f"{region.area_m2:.4g} m2 would put {lam:.4g} defects in it (at most {MAX_DEFECTS})")
    n = int(rng.poisson(lam))
    D = np.sort(power_law_sample(rng, n, pop.d_min_m, pop.d_max_m, pop.exponent))[::-1]  # largest first
    depth = D * rng.uniform(*pop.depth_ratio, size=n)
    return region, D, -depth if pop.kind == "protrusion" else depth


def population_place(region: _Region, D: np.ndarray, depth: np.ndarray, placed: list[Defect]) -> list[Defect]:
    """Positions for the drawn defects, avoiding ``placed`` and one another (:class:`ConfigError` if
    one does not fit in ``PLACE_TRIES`` tries)."""
    pop, model = region.pop, region.model
    c = [d.centre_T for d in placed]
    r = [d.radius_m for d in placed]
    out = []
    for k, (Dk, dk) in enumerate(zip(D, depth)):
        fits = None
        for _ in range(PLACE_TRIES // 20):
            pts, faces = region.draw(20)
            for p, fi in zip(pts[region.inside(pts)], faces[region.inside(pts)]):
                n = model.face_normals_T[fi]
                d = Defect(pop.kind, p, n, tangent_axis(n), float(Dk), float(Dk), float(dk), source=pop.source)
                if c and (np.linalg.norm(np.asarray(c) - p, axis=1) < np.asarray(r) + d.radius_m).any():
                    continue
                if support_problem(model, d) is None:
                    fits = d
                    break
            if fits is not None:
                break
        if fits is None:
            raise ConfigError(f"{pop.source}: placed {k} of {len(D)} defects; the next ({Dk * 1e3:.1f} mm) found no free, "
                              f"smooth place in {PLACE_TRIES} tries (lower density_per_m2 or d_max_mm)")
        out.append(fits)
        c.append(fits.centre_T)
        r.append(fits.radius_m)
    return out


# ---- the mesh --------------------------------------------------------------------------------------
def _levels(d: Defect, vertices_across: int, step_edge_m: float) -> tuple[float, float, float]:
    """(footprint edge, zone margin, outline edge or inf) [m]."""
    h = d.resolution_m(vertices_across)
    return h, 2.0 * h, min(h, step_edge_m) if d.kind in STEPPED else math.inf


def estimate_new_faces(defects: list[Defect], vertices_across: int, step_edge_m: float) -> float:
    """Faces that refining around ``defects`` adds, estimated from the areas to refine (a bisection
    mesh with longest edge h has faces of h²/10 and more)."""
    total = 0.0
    for d in defects:
        h, m, h_e = _levels(d, vertices_across, step_edge_m)
        L, W = d.size_m, d.width_m
        if d.kind == "gouge":  # the footprint grown by the margin
            area = (L - W) * (W + 2.0 * m) + math.pi * (0.5 * W + m) ** 2
        elif d.kind == "missing_panel":
            area = (L + 2.0 * m) * (W + 2.0 * m)
        else:
            area = math.pi * (d.radius_m + m) ** 2
        total += 10.0 * area / (h * h)
        if math.isfinite(h_e):  # the band along the outline, 4 h_e wide
            perimeter = 2.0 * (L + W) if d.kind == "missing_panel" else math.pi * L
            total += 10.0 * perimeter * 4.0 * h_e / (h_e * h_e)
    return total


def check_estimate(n_defects: int, est: float, max_new_faces: int) -> None:
    """Refuse (:class:`ConfigError`, one line) a refinement estimated past ``max_new_faces``."""
    if est > max_new_faces:
        raise ConfigError(f"damage: refining the as-built mesh around {n_defects} defects would add about {est:.3g} "
                          f"faces (~{est * BYTES_PER_FACE / 1e9:.2g} GB; damage.max_new_faces is {max_new_faces}); "
                          f"lower damage.vertices_across or raise the limit")


def _asbuilt_offset(surface: ShapeModel, defects: list[Defect]) -> np.ndarray:
    """Offset [m] along each defect's normal from its model centre to the as-built surface."""
    if not defects:
        return np.zeros(0)
    c = np.array([d.centre_T for d in defects])
    n = np.array([d.normal_T for d in defects])
    look = np.array([0.05 + 0.5 * d.radius_m for d in defects])
    t, _, _ = surface.cast_rays(c + look[:, None] * n, -n)
    return np.where(np.isfinite(t), look - t, 0.0)


def _gate(d: Defect) -> float:
    """Distance [m] along the normal from the centre within which vertices belong to the defect."""
    return 2.0 * _tol(d.radius_m) + abs(d.depth_m if math.isfinite(d.depth_m) else 0.0)


def _criterion(defects: list[Defect], vertices_across: int, step_edge_m: float):
    levels = [_levels(d, vertices_across, step_edge_m) for d in defects]
    centres = np.array([d.centre_T for d in defects])

    def need(c, r, longest):
        required = np.full(len(c), np.inf)
        tree = cKDTree(c)
        reach = [d.radius_m + m + float(r.max()) + 4.0 * h_e if math.isfinite(h_e) else d.radius_m + m + float(r.max())
                 for d, (_, m, h_e) in zip(defects, levels)]
        for d, (h, m, h_e), idx in zip(defects, levels, tree.query_ball_point(centres, reach)):
            idx = np.asarray(idx, dtype=np.int64)
            if not idx.size:
                continue
            u, v, w = d.local(c[idx])
            ri = r[idx]
            near_plane = np.abs(w) < ri + _gate(d)
            sd = d.outline_distance(u, v)
            zone = near_plane & (sd < ri + m)
            required[idx[zone]] = np.minimum(required[idx[zone]], h)
            if math.isfinite(h_e):
                band = near_plane & (np.abs(sd) < ri + 2.0 * h_e)
                required[idx[band]] = np.minimum(required[idx[band]], h_e)
        return longest > required

    return need


def damage_surface(surface: ShapeModel, defects: list[Defect], *, vertices_across: int = 12,
                   step_edge_m: float = 5e-4, max_new_faces: int = 2_000_000) -> tuple[ShapeModel, list[Defect]]:
    """The as-built ``surface`` with ``defects`` in it, and the defects as placed on it (centres moved
    onto the as-built surface, holes' depths measured). See the module docstring."""
    if not defects:
        return surface, []
    check_estimate(len(defects), estimate_new_faces(defects, vertices_across, step_edge_m), max_new_faces)
    w0 = _asbuilt_offset(surface, defects)
    defects = [replace(d, centre_T=d.centre_T + w * d.normal_T) for d, w in zip(defects, w0)]

    v0, f0 = surface.vertices_T, surface.faces
    tri = v0[f0]
    cen = tri.mean(axis=1)
    size = np.linalg.norm(tri - cen[:, None], axis=2).max(axis=1)
    reach = np.array([d.radius_m + 4.0 * _levels(d, vertices_across, step_edge_m)[1] for d in defects])
    near = np.zeros(len(f0), dtype=bool)
    tree = cKDTree(cen)
    for k, idx in enumerate(tree.query_ball_point([d.centre_T for d in defects], reach + float(size.max()))):
        idx = np.asarray(idx, dtype=np.int64)
        near[idx[np.linalg.norm(cen[idx] - defects[k].centre_T, axis=1) < reach[k] + size[idx]]] = True
    try:
        v, f = refine_local(v0, f0, _criterion(defects, vertices_across, step_edge_m), near,
                            max_new_faces=max_new_faces)
    except RefinementTooLarge:
        raise ConfigError(f"damage: refining the as-built mesh around {len(defects)} defects passed "
                          f"damage.max_new_faces ({max_new_faces}); lower damage.vertices_across or raise the limit") from None
    v = v.copy()
    moved = np.zeros(len(v), dtype=bool)  # the vertices that can lie in a footprint: near faces' and the new ones
    moved[f0[near].ravel()] = True
    moved[len(v0):] = True
    cand = np.flatnonzero(moved)
    vtree = cKDTree(v[cand])
    fsel = np.flatnonzero(moved[f].all(axis=1))
    fcen = v[f[fsel]].mean(axis=1)
    drop = np.zeros(len(f), dtype=bool)
    for d in defects:
        if d.kind == "hole":
            fu, fv, fw = d.local(fcen)
            drop[fsel[(np.abs(fw) < _gate(d)) & (d.outline_distance(fu, fv) < 0.0)]] = True
            continue
        idx = cand[np.asarray(vtree.query_ball_point(d.centre_T, d.radius_m * 1.001 + 1e-9), dtype=np.int64)]
        u, vv, w = d.local(v[idx])
        sel = (np.abs(w) < _gate(d)) & (d.outline_distance(u, vv) < 0.0)
        v[idx[sel]] += d.height(u[sel], vv[sel])[:, None] * d.normal_T
    out = ShapeModel(v, f[~drop], name=surface.name)
    holes = [i for i, d in enumerate(defects) if d.kind == "hole"]
    if holes:
        c = np.array([defects[i].centre_T for i in holes])
        n = np.array([defects[i].normal_T for i in holes])
        t, _, _ = out.cast_rays(c + 1e-3 * n, -n)
        for i, ti in zip(holes, t - 1e-3):
            defects[i] = replace(defects[i], depth_m=float(ti) if ti < HOLE_LOOK_M else math.inf)
    return out, defects


# ---- truth and the config ----------------------------------------------------------------------------
def write_truth(defects: list[Defect], path) -> Path:
    """The truth list as CSV (``TRUTH_COLUMNS``): centres on the as-built surface in T [m], sizes and
    depths [mm] (depth negative for a protrusion's height, ``inf`` for a hole with nothing below),
    normal and axis in T."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(TRUTH_COLUMNS)
        for i, d in enumerate(defects):
            w.writerow([i, d.kind, d.source, *(f"{x:.6f}" for x in d.centre_T), f"{d.size_m * 1e3:.4f}",
                        f"{d.width_m * 1e3:.4f}", f"{d.depth_m * 1e3:.4f}", *(f"{x:.6f}" for x in d.normal_T),
                        *(f"{x:.6f}" for x in d.axis_T)])
    return path


def damage_summary(defects: list[Defect]) -> dict:
    """``{"defects_n": N, "by_kind": {kind: n}}`` for the run summary."""
    kinds: dict[str, int] = {}
    for d in defects:
        kinds[d.kind] = kinds.get(d.kind, 0) + 1
    return {"defects_n": len(defects), "by_kind": kinds}


def population_seed(seed: int | str, run_seed: int, j: int) -> int | np.random.SeedSequence:
    """Population ``j``'s seed: its own, or for ``"run"`` a stream of the run's seed of its own (spawn key
    ``(0xDA, j)``: apart from the run's other streams, :func:`evnav.sim.build.random_streams`)."""
    return np.random.SeedSequence(run_seed, spawn_key=(0xDA, j)) if seed == "run" else int(seed)


def population_from_config(p, seed: int | np.random.SeedSequence, source: str) -> Population:
    """The :class:`Population` (SI units) of a :class:`evnav.config.PopulationConfig` ``p`` drawn with ``seed``."""
    return Population(p.kind, np.array(p.box_min_T), np.array(p.box_max_T),
                      None if p.normal_T is None else np.array(p.normal_T) / np.linalg.norm(p.normal_T),
                      math.radians(p.cone_deg), p.density_per_m2, p.d_min_mm * 1e-3, p.d_max_mm * 1e-3,
                      p.exponent, tuple(p.depth_ratio), seed, source=source)


def damage_from_config(cfg: DamageConfig, model: ShapeModel, surface: ShapeModel,
                       run_seed: int = 0) -> tuple[ShapeModel, list[Defect]]:
    """The damaged as-built surface and the truth list from a scenario's ``damage`` section
    (``surface`` itself and ``[]`` when it has none); ``run_seed`` seeds the populations whose seed is
    ``"run"``."""
    if not cfg.defects and not cfg.populations:
        return surface, []
    placed = []
    for i, c in enumerate(cfg.defects):
        size = c.size_mm * 1e-3
        width = c.width_mm * 1e-3 if c.width_mm is not None else size
        depth = math.nan if c.kind == "hole" else (-1.0 if c.kind == "protrusion" else 1.0) * c.depth_mm * 1e-3
        placed.append(place_defect(model, c.kind, c.centre_T, size, width, depth, c.axis_T, c.rim_frac,
                                   source=f"damage.defects.{i}"))
    check_overlaps(placed)
    draws = []
    for j, p in enumerate(cfg.populations):
        pop = population_from_config(p, population_seed(p.seed, run_seed, j), f"damage.populations.{j}")
        draws.append(population_draw(model, pop))
    step = cfg.step_edge_mm * 1e-3
    est = estimate_new_faces(placed, cfg.vertices_across, step) + sum(
        estimate_new_faces([Defect(r.pop.kind, np.zeros(3), np.eye(3)[2], np.eye(3)[0], float(Dk), float(Dk), 0.0)
                            for Dk in D], cfg.vertices_across, step) for r, D, _ in draws)
    check_estimate(len(placed) + sum(len(D) for _, D, _ in draws), est, cfg.max_new_faces)  # before placing
    for region, D, depth in draws:
        placed += population_place(region, D, depth, placed)
    return damage_surface(surface, placed, vertices_across=cfg.vertices_across, step_edge_m=step,
                          max_new_faces=cfg.max_new_faces)
