"""Damage in the as-built surface (evnav.sim.defects, evnav.sim.damage, evnav.geometry.refine).

The expected shapes are the closed-form profiles written out here again; the laser's measured depth is
compared with them within the linear-interpolation bound of the mesh that carries them (h²/2 · the
largest second derivative, h the longest edge over the footprint), away from the profile's kinks.
"""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest
import trimesh
from scipy import stats

from evnav.config import ConfigError, parse_config
from evnav.geometry.loading import subdivide
from evnav.geometry.shape import ShapeModel
from evnav.sensors.laser import LaserRig, simulate_profile
from evnav.sim.asbuilt import as_built
from evnav.sim.damage import (
    Population,
    damage_from_config,
    damage_surface,
    place_defect,
    population_draw,
    population_place,
    write_truth,
)

RIG = LaserRig.paper()
FLOOR_M = 2e-6  # float32 ray casting on a 1 m plate, and the triangulation


def _plate(half: float = 0.5, z: float = 0.0) -> ShapeModel:
    v = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]])
    return subdivide(ShapeModel(v, [[0, 1, 2], [0, 2, 3]], name="plate"), 0.1)


def _two_plates(gap: float) -> ShapeModel:
    a, b = _plate(), _plate(0.3, -gap)
    return ShapeModel(np.vstack([a.vertices_T, b.vertices_T]), np.vstack([a.faces, b.faces + len(a.vertices_T)]))


def _scan(scene, xs, ys=(0.0,)) -> np.ndarray:
    """Points in T measured by the geometric laser looking down -z_T from the REF distance, the fan
    along y_T, centred at each (x, y) [m]; no stripe noise."""
    out = []
    for x in xs:
        for y in ys:
            T = np.eye(4)
            T[:3, :3] = np.diag([1.0, -1.0, -1.0])
            T[:3, 3] = [x, y, RIG.s_m]
            p = simulate_profile(RIG, T, scene, 0.0, np.random.default_rng(0), 0.0)
            out.append(p.pts_S @ T[:3, :3].T + T[:3, 3])
    return np.vstack(out)


def _plane_edges(mesh: ShapeModel, d) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Face centroids in the defect's tangent plane (u, v) [m] and each face's longest edge there [m]."""
    p = mesh.vertices_T[mesh.faces] - d.centre_T
    q = np.stack([p @ d.axis_T, p @ np.cross(d.normal_T, d.axis_T)], axis=-1)
    c = q.mean(axis=1)
    return c[:, 0], c[:, 1], np.linalg.norm(q[:, [1, 2, 0]] - q, axis=2).max(axis=1)


# ---- closed forms (written out independently of evnav.sim.defects) -----------------------------------
def crater(r, D, d, h):
    R = D / 2
    return np.where(r <= R, -d + (d + h) * (r / R) ** 2, np.where(r < D, h * (D - r) ** 2 / R**2, 0.0))


def dent(r, D, d):
    return np.where(r < D / 2, -0.5 * d * (1 + np.cos(2 * np.pi * r / D)), 0.0)


def gouge(u, v, L, W, d):
    rho = np.hypot(np.maximum(np.abs(u) - (L - W) / 2, 0), v)
    return np.where(rho < W / 2, -d * (1 - 4 * rho**2 / W**2), 0.0)


def cap(r, D, h):
    R = D / 2
    rho = (R**2 + h**2) / (2 * h)  # sphere radius through the rim and the apex
    return np.where(r < R, np.sqrt(np.maximum(rho**2 - r**2, 0)) - rho + h, 0.0)


CASES = {  # kind: (size, width, depth [m], axis, analytic(u, v), kink distance(u, v), curvature bound(u, v))
    "crater": (0.010, 0.010, 0.003, None, lambda u, v: crater(np.hypot(u, v), 0.010, 0.003, 0.0006),
               lambda u, v: np.abs(np.hypot(u, v) - 0.005), lambda u, v: 2 * 0.0036 / 0.005**2),
    "dent": (0.020, 0.020, 0.0015, None, lambda u, v: dent(np.hypot(u, v), 0.020, 0.0015),
             lambda u, v: np.full(np.shape(u), np.inf), lambda u, v: 2 * np.pi**2 * 0.0015 / 0.020**2),
    "gouge": (0.030, 0.004, 0.001, [1.0, 0.0, 0.0], lambda u, v: gouge(u, v, 0.030, 0.004, 0.001),
              lambda u, v: np.abs(np.hypot(np.maximum(np.abs(u) - 0.013, 0), v) - 0.002),
              lambda u, v: 8 * 0.001 / 0.004**2),
    "protrusion": (0.012, 0.012, -0.004, None, lambda u, v: cap(np.hypot(u, v), 0.012, 0.004),
                   lambda u, v: np.abs(np.hypot(u, v) - 0.006),
                   lambda u, v: (lambda rho, r: rho**2 / np.maximum(rho**2 - r**2, 1e-12) ** 1.5)(
                       (0.006**2 + 0.004**2) / 0.008, np.minimum(np.hypot(u, v), 0.0055))),
    "missing_panel": (0.060, 0.040, 0.003, [1.0, 0.0, 0.0],
                      lambda u, v: np.where((np.abs(u) < 0.030) & (np.abs(v) < 0.020), -0.003, 0.0),
                      lambda u, v: np.minimum(np.abs(np.abs(u) - 0.030), np.abs(np.abs(v) - 0.020)),
                      lambda u, v: 0.0),
}


@pytest.mark.parametrize("kind", list(CASES))
def test_laser_measures_the_closed_form_profile(kind):
    size, width, depth, axis, shape, kink, curv = CASES[kind]
    plate = _plate()
    d0 = place_defect(plate, kind, [0.0, 0.0, 0.1], size, width, depth, axis_T=axis, source="t")
    surf, (d,) = damage_surface(plate, [d0])
    L = max(size, width)
    pts = _scan(surf, np.linspace(-0.5 * L, 0.5 * L, 9))
    u, v, w = (pts - d.centre_T) @ d.axis_T, (pts - d.centre_T) @ np.cross(d.normal_T, d.axis_T), pts[:, 2]
    foot = np.abs(u) < 0.55 * L
    cu, cv, edge = _plane_edges(surf, d)
    h = float(edge[d.outline_distance(cu, cv) < 0].max())  # the longest edge over the footprint
    # a step's wall spans one outline edge (0.5 mm), a kink bends within one footprint edge
    away = kink(u, v) > (1e-3 if kind == "missing_panel" else h)
    sel = foot & away
    tol = 0.5 * h * h * curv(u[sel], v[sel]) + FLOOR_M
    err = w[sel] - shape(u[sel], v[sel])
    assert sel.sum() > 200, f"{kind}: only {sel.sum()} points compared"
    assert (np.abs(err) <= tol).all(), f"{kind}: worst {np.abs(err).max() * 1e6:.1f} um over {np.max(tol) * 1e6:.1f}"
    deep = -shape(u[sel], v[sel]).min() if depth > 0 else shape(u[sel], v[sel]).max()
    assert deep > 0.7 * abs(depth)  # the scan did pass over the deepest (highest) part


def test_hole_shows_the_structure_below_or_nothing():
    D = 0.020  # the camera looks 12 deg off the beam: through a 20 mm hole it sees a floor 10 mm down
    for scene, below in ((_plate(), None), (_two_plates(0.01), 0.01)):
        d0 = place_defect(scene, "hole", [0.0, 0.0, 0.05], D, D, math.nan, source="t")
        surf, (d,) = damage_surface(scene, [d0])
        assert (d.depth_m == math.inf) if below is None else abs(d.depth_m - below) < 1e-5
        pts = _scan(surf, np.linspace(-0.008, 0.008, 5))
        r = np.hypot(pts[:, 0], pts[:, 1])
        inside = r < D / 2 - 1e-3
        assert not (inside & (np.abs(pts[:, 2]) < 1e-3)).any()  # no skin seen inside the hole
        if below is not None:
            deep = np.abs(pts[:, 2] + below) < FLOOR_M
            assert (deep == (inside | (np.abs(pts[:, 2]) > 1e-3))).sum() > 0.9 * len(pts)
            assert deep[inside].all() and inside.sum() > 100
        outside = r > D / 2 + 1e-3
        assert (np.abs(pts[outside, 2]) < FLOOR_M).all()


def _cylinder_asbuilt():
    m = trimesh.creation.cylinder(radius=2.1, height=2.0, sections=192)
    model = ShapeModel(m.vertices, m.faces, name="cyl")
    return model, as_built(model, rms_m=0.002, corr_len_m=0.5, rng=np.random.default_rng(3), max_edge_m=0.1)


CYL_DEFECTS = [("crater", [2.2, 0.0, -0.6], 0.004, 0.004, 0.001, None), ("dent", [2.1, 0.05, -0.3], 0.03, 0.03, 0.001, None),
               ("gouge", [2.1, -0.05, 0.0], 0.04, 0.003, 0.0008, [0, 0.3, 1]),
               ("hole", [2.1, 0.0, 0.25], 0.008, 0.008, math.nan, None),
               ("missing_panel", [2.1, 0.0, 0.55], 0.08, 0.05, 0.002, [0, 0, 1]),
               ("protrusion", [2.1, 0.1, 0.8], 0.01, 0.01, -0.003, None)]


@pytest.fixture(scope="module")
def damaged_cylinder():
    model, ab = _cylinder_asbuilt()
    placed = [place_defect(model, k, c, s, w, d, a, source=f"t.{i}") for i, (k, c, s, w, d, a) in enumerate(CYL_DEFECTS)]
    surf, defects = damage_surface(ab, placed)
    return model, ab, surf, defects


def test_mesh_outside_the_footprints_is_unchanged(damaged_cylinder):
    _, ab, surf, defects = damaged_cylinder
    n0 = len(ab.vertices_T)
    c = np.array([d.centre_T for d in defects])
    r = np.array([d.radius_m for d in defects])
    gap = np.linalg.norm(ab.vertices_T[:, None] - c[None], axis=2) - r[None]
    outside = (gap > 1e-6).all(axis=1)
    assert outside.sum() > 0.99 * n0
    assert np.array_equal(surf.vertices_T[:n0][outside], ab.vertices_T[outside])  # vertex for vertex
    assert not np.array_equal(surf.vertices_T[:n0][~outside], ab.vertices_T[~outside])  # inside did move
    # faces farther than two base edges (0.1 m) from every footprint are all still there, as they were
    far = (np.linalg.norm(ab.vertices_T[ab.faces].mean(axis=1)[:, None] - c[None], axis=2) - r[None] > 0.2).all(axis=1)
    kept = {tuple(f) for f in surf.faces.tolist()}
    assert all(tuple(f) in kept for f in ab.faces[far].tolist())
    # refinement is local: every new vertex lies within a footprint and two base edges of it
    new = surf.vertices_T[n0:]
    assert (np.linalg.norm(new[:, None] - c[None], axis=2) - r[None]).min(axis=1).max() < 0.2
    assert 1000 < len(new) < 200_000


def test_ten_vertices_across_every_defect(damaged_cylinder):
    _, _, surf, defects = damaged_cylinder
    for d in defects:
        u, v, edge = _plane_edges(surf, d)  # "across" is in the tangent plane: walls stretch edges in 3-D
        w = (surf.vertices_T[surf.faces].mean(axis=1) - d.centre_T) @ d.normal_T
        smallest = min(d.size_m, d.width_m)
        if d.kind in ("gouge", "missing_panel"):
            inside = (np.abs(u) < d.size_m / 2) & (np.abs(v) < d.width_m / 2)
        elif d.kind == "hole":  # its faces are gone: the ring just outside its rim is what resolves it
            inside = np.abs(np.hypot(u, v) - d.size_m / 2 - 5e-4) < 5e-4
            assert edge[inside & (np.abs(w) < 0.02)].max() <= 5e-4  # the outline's edge (step_edge_mm)
            assert (np.hypot(u, v)[np.abs(w) < 0.02] > d.size_m / 2 - 5e-4).all()  # nothing left inside
        else:
            inside = np.hypot(u, v) < d.size_m / 2
        inside &= np.abs(w) < 0.02
        assert inside.sum() > 50 and edge[inside].max() <= smallest / 10, d.kind
        # count them: vertices on a strip along the smallest dimension through the centre
        vs = surf.vertices_T - d.centre_T
        vu, vv = vs @ d.axis_T, vs @ np.cross(d.normal_T, d.axis_T)
        along, across = (vv, vu) if d.kind in ("gouge", "missing_panel") else (vu, vv)
        strip = (np.abs(across) < smallest / 10) & (np.abs(along) < smallest / 2) & (np.abs(vs @ d.normal_T) < 0.02)
        if d.kind == "hole":  # across the hole there is no mesh: count around its rim instead
            strip = (np.abs(np.hypot(vu, vv) - d.size_m / 2) < 5e-4) & (np.abs(vs @ d.normal_T) < 0.02)
            along = np.arctan2(vv, vu) * d.size_m / 2
        assert len(np.unique(np.round(along[strip] / (smallest / 20)))) >= 10, d.kind


def test_centre_is_projected_onto_the_nearest_surface(damaged_cylinder):
    d = place_defect(_plate(), "crater", [0.1, 0.2, 0.3], 0.01, 0.01, 0.002, source="t")
    assert np.allclose(d.centre_T, [0.1, 0.2, 0.0], atol=1e-6) and np.allclose(d.normal_T, [0, 0, 1])
    model = damaged_cylinder[0]
    p = np.array([2.4, 0.31, -0.2])
    d = place_defect(model, "dent", p, 0.02, 0.02, 0.001, source="t")
    # the 192-gon's facet through azimuth phi: normal at the facet centre, plane at R cos(pi/192)
    k = np.floor(np.arctan2(p[1], p[0]) / (2 * np.pi / 192))
    mid = (k + 0.5) * 2 * np.pi / 192
    n = np.array([np.cos(mid), np.sin(mid), 0.0])
    foot = p - (p @ n - 2.1 * np.cos(np.pi / 192)) * n
    assert np.allclose(d.centre_T, foot, atol=1e-5) and np.allclose(d.normal_T, n, atol=1e-9)
    # the truth centre lies on the as-built surface, along the normal from there
    _, ab, _, placed = damaged_cylinder
    for q in placed:
        _, _, dist = ab.closest(q.centre_T[None])
        assert dist[0] < 1e-5


def _cdf(D, lo, hi, a):
    return (lo**-a - D**-a) / (lo**-a - hi**-a)


def test_power_law_population_sizes_and_count():
    plate = _plate(2.5)
    pop = Population("crater", np.array([-2.0, -2.0, -0.1]), np.array([2.0, 2.0, 0.1]), None, math.pi / 2,
                     40.0, 0.002, 0.02, 2.5, (0.2, 0.5), seed=7, source="damage.populations.0")
    region, D, depth = population_draw(plate, pop)
    lam = 40.0 * 16.0
    assert abs(region.area_m2 - 16.0) < 0.1 and abs(len(D) - lam) < 4 * math.sqrt(lam)
    placed = population_place(region, D, depth, [])
    sizes = np.array([d.size_m for d in placed])
    assert stats.kstest(sizes, lambda x: _cdf(x, 0.002, 0.02, 2.5)).pvalue > 0.05
    assert stats.kstest(sizes, lambda x: _cdf(x, 0.002, 0.02, 1.5)).pvalue < 1e-3  # the test can tell
    ratio = np.array([d.depth_m / d.size_m for d in placed])
    assert ratio.min() >= 0.2 and ratio.max() <= 0.5
    c = np.array([d.centre_T for d in placed])
    assert (np.abs(c[:, :2]) <= 2.0).all()
    r = np.array([d.radius_m for d in placed])
    gap = np.linalg.norm(c[:, None] - c[None], axis=2) - r[:, None] - r[None]
    assert (gap[~np.eye(len(c), dtype=bool)] >= 0).all()  # no footprints overlap


def _damage(spec):
    return parse_config({"damage": spec}).damage


def test_population_seeded_by_the_run():
    """``seed: run``: the same run seed draws the same population, another run seed another one; a
    population's own seed ignores the run's."""
    plate = _plate(0.5)
    spec = {"box_min_T": [-0.4, -0.4, -0.1], "box_max_T": [0.4, 0.4, 0.1], "density_per_m2": 60,
            "d_min_mm": 3, "d_max_mm": 10, "depth_ratio": [0.2, 0.3], "seed": "run"}

    def centres(seed, run_seed):
        _, placed = damage_from_config(_damage({"populations": [{**spec, "seed": seed}]}), plate, plate, run_seed)
        return np.array([d.centre_T for d in placed])

    a, b, c = centres("run", 1), centres("run", 1), centres("run", 2)
    assert len(a) > 10 and np.array_equal(a, b)
    assert len(a) != len(c) or not np.allclose(a, c)
    assert np.array_equal(centres(5, 1), centres(5, 2))
    for bad in (-1, "8", "runs", True):
        with pytest.raises(ConfigError, match=r"damage\.populations\.0\.seed"):
            _damage({"populations": [{**spec, "seed": bad}]})


def test_bad_input_names_the_entry():
    plate = _plate()
    crater = {"kind": "crater", "centre_T": [0.0, 0.0, 0.0], "size_mm": 10, "depth_mm": 3}
    cases = [
        ({"defects": [crater, {**crater, "centre_T": [0.0, 0.0, 0.7]}]}, r"damage\.defects\.1\.centre_T: .*0\.700 m from"),
        ({"defects": [crater, {**crater, "centre_T": [0.015, 0.0, 0.0]}]},
         r"damage\.defects\.1: overlaps damage\.defects\.0 \(centres 15\.0 mm apart"),
        ({"populations": [{"box_min_T": [-1, -1, -1], "box_max_T": [1, 1, 1], "density_per_m2": 2e5,
                           "d_min_mm": 2, "d_max_mm": 5}]}, r"damage\.populations\.0\.density_per_m2: .*would put 2e\+05"),
        ({"defects": [crater], "vertices_across": 200, "max_new_faces": 1000},
         r"damage: refining .*damage\.max_new_faces is 1000"),
    ]
    for spec, pattern in cases:
        with pytest.raises(ConfigError, match=pattern) as e:
            damage_from_config(_damage(spec), plate, plate)
        assert "\n" not in str(e.value)
    for spec, pattern in [({"defects": [{**crater, "size_mm": 0.5}]}, r"damage\.defects\.0\.size_mm: size must be within"),
                          ({"defects": [{**crater, "size_mm": 1200}]}, r"damage\.defects\.0\.size_mm"),
                          ({"populations": [{"box_min_T": [0, 0, 0], "box_max_T": [1, 1, 1], "density_per_m2": 1,
                                             "d_min_mm": 0.5, "d_max_mm": 5}]}, r"damage\.populations\.0\.d_min_mm")]:
        with pytest.raises(ConfigError, match=pattern):
            _damage(spec)


def test_footprint_across_a_feature_is_refused():
    bolt = trimesh.creation.box((0.02, 0.02, 0.02), transform=trimesh.transformations.translation_matrix([0.01, 0, 0.06]))
    m = trimesh.util.concatenate([trimesh.creation.box((1.0, 1.0, 0.1)), bolt])
    model = ShapeModel(m.vertices, m.faces)
    with pytest.raises(ConfigError, match=r"t: its footprint .* does not lie on one smooth surface"):
        place_defect(model, "crater", [0.0, 0.0, 0.05], 0.03, 0.03, 0.005, source="t")
    place_defect(model, "crater", [0.2, 0.0, 0.05], 0.03, 0.03, 0.005, source="t")  # beside it: fine


def test_truth_csv(tmp_path, damaged_cylinder):
    defects = damaged_cylinder[3]
    path = write_truth(defects, tmp_path / "inspection" / "damage_truth.csv")
    rows = list(csv.DictReader(path.open()))
    assert [r["kind"] for r in rows] == [d.kind for d in defects]
    for r, d in zip(rows, defects):
        assert np.allclose([float(r[k]) for k in ("x_T_m", "y_T_m", "z_T_m")], d.centre_T, atol=1e-6)
        assert float(r["size_mm"]) == pytest.approx(d.size_m * 1e3) and float(r["depth_mm"]) == pytest.approx(d.depth_m * 1e3)
    assert float(rows[-1]["depth_mm"]) == pytest.approx(-3.0)  # a protrusion's height is a negative depth
    assert rows[3]["kind"] == "hole" and float(rows[3]["depth_mm"]) > 1000  # the far side of the cylinder, or none


@pytest.mark.slow
def test_closed_loop_over_the_damage_demo(tmp_path):
    """30 s of damage-demo: the navigator (which knows only the undamaged model) keeps tracking over the
    missing panel, the protrusion and the craters, the laser sees the panel's 3 mm step, and the truth
    list and its count reach the results folder."""
    from evnav.sim.run import resolve_scenario, run

    cfg = resolve_scenario("damage-demo", {"duration_s": 30})
    res = run(cfg, tmp_path / "out", plots=False)
    rows = list(csv.DictReader((res.out_dir / "inspection" / "damage_truth.csv").open()))
    assert res.summary["damage"]["defects_n"] == len(rows) >= 30
    assert res.summary["damage"]["by_kind"]["missing_panel"] == 1 and res.summary["damage"]["by_kind"]["crater"] >= 25
    nav = res.summary["nav"]
    # 60 s, seeds 1-3: position RMS 5-25 mm with the damage, within 1.4 mm of the same seed without it
    assert nav["time_in_state_s"]["lost"] == 0.0 and nav["pos_err_rms_m"] < 0.03
    assert nav["fixes_accepted"] >= 0.9 * cfg.duration_s / cfg.nav.scan_window_s
    # the measured points (placed with the true pose) step 3 mm down into the missing panel
    panel = next(r for r in rows if r["kind"] == "missing_panel")
    c = np.array([float(panel[k]) for k in ("x_T_m", "y_T_m", "z_T_m")])
    n = np.array([float(panel[k]) for k in ("normal_x_T", "normal_y_T", "normal_z_T")])
    a = np.array([float(panel[k]) for k in ("axis_x_T", "axis_y_T", "axis_z_T")])
    pts = res.log["points"]["laser_pts_T"]
    s = pts - c
    u, v, w = s @ a, s @ np.cross(n, a), s @ n
    # beside it across track, in the swath and clear of the rail's shadow (along track a seam is near)
    inside = (np.abs(u) < 0.06) & (np.abs(v) < 0.02)
    # (the swath's edge is near |v| = 35 mm, so the ring's count moves with the path: 92-119 points)
    ring = (np.abs(u) < 0.06) & (np.abs(v) > 0.027) & (np.abs(v) < 0.040) & (np.abs(w) < 0.01)
    assert inside.sum() > 100 and ring.sum() > 50
    step = np.median(w[ring]) - np.median(w[inside])
    assert abs(step - 0.003) < 5e-4, step
