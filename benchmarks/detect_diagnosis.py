"""Why the inspection product misses a defect or raises a false alarm, on a flight saved by ``strip_trade.py fly``.

World side (reads the truth): the product is rebuilt on the saved points (``variant`` as in strip_trade's
``product``) and, with the flight's true and estimated poses (``poses.npz``), each point is moved to where it
truly lay (``x_true = T_true(t) T_nav(t)^-1 x``). Per defect >= ``--min-size`` mm: its points (all, in the
grid, good, tested: smooth and sure), the residual (deviation less the neighbourhood plane) in rings of its
radius against the closed-form profile's mean there, its 1 mm bins beyond their LoD95 and the best cluster's
z; which test takes it out. Per false alarm: where it lies (distance to a model crease, to a model step,
the strips and times of its points, its depth and z).

Usage: ``python benchmarks/detect_diagnosis.py runs/s1 [variant]``.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree
from scipy.special import erfinv

import strip_trade as st


def _poses_at(t, tt, p, q):
    """Position and DCM C_OB at times ``t``: the logged poses interpolated as the placer does (position linear,
    attitude slerp; :func:`evnav.inspection.poses.interpolate_poses`)."""
    from evnav.inspection.poses import interpolate_poses, quat_to_dcm_batch

    i = np.clip(np.searchsorted(tt, t, side="right"), 1, len(tt) - 1)
    pp, qq = interpolate_poses(t, tt[i - 1], p[i - 1], q[i - 1], tt[i], p[i], q[i])
    return pp, quat_to_dcm_batch(qq)


def true_points(pts_T: np.ndarray, t: np.ndarray, poses) -> np.ndarray:
    """Each placed point moved from the navigator's pose to the true one at its time [m, T]."""
    from evnav import frames

    T_OT = poses["T_OT"]
    T_TO = frames.transform_inv(T_OT)
    x_O = pts_T @ T_OT[:3, :3].T + T_OT[:3, 3]
    out = np.empty_like(pts_T)
    for a in range(0, len(t), 500_000):
        s = slice(a, a + 500_000)
        pn, Cn = _poses_at(t[s], poses["nav_t"], poses["nav_p_O"], poses["nav_q_OB"])
        pt, Ct = _poses_at(t[s], poses["truth_t"], poses["truth_p_O"], poses["truth_q_OB"])
        x_B = np.einsum("nji,nj->ni", Cn, x_O[s] - pn)
        out[s] = (np.einsum("nij,nj->ni", Ct, x_B) + pt) @ T_TO[:3, :3].T + T_TO[:3, 3]
    return out


def _bins(cp, r, s_pt, s_ref, bin_m=0.001):
    from evnav.inspection.cells import pack, voxel_keys

    key, inv = np.unique(pack(voxel_keys(cp, bin_m)), return_inverse=True)
    nb = len(key)
    n = np.bincount(inv, minlength=nb).astype(float)
    mu = np.bincount(inv, r, nb) / n
    sb = np.bincount(inv, s_ref, nb) / n
    lod = 1.96 * np.sqrt(s_pt**2 / n + sb**2)
    return n, mu, lod, sb


def defect_report(d, res, x_true, r, tested, sigma_pt, labels, feat_tree, step_tree):
    """One defect's numbers (see the module docstring); ``feature_mm``, ``step_mm`` the distance from its
    centre to the nearest feature and step cell [mm]."""
    from evnav.sim.defects import crater_height

    u, v, w = d.local(x_true)
    rr = np.hypot(u, v)
    R = 0.5 * d.size_m
    near = (rr < R) & (np.abs(w) < 0.02)
    det = res.detail
    idx = det["idx"]
    inb = near & (idx >= 0)
    out = {"kind": d.kind, "size_mm": round(d.size_m * 1e3, 2), "depth_mm": round(d.depth_m * 1e3, 2),
           "n_bowl": int(near.sum()), "n_grid": int(inb.sum()), "n_good": int((inb & det["good"]).sum()),
           "n_sure": int((inb & det["sure"]).sum()), "n_tested": int((near & tested).sum())}
    c = d.centre_T
    out["feature_mm"] = round(float(feat_tree.query(c)[0]) * 1e3, 1) if feat_tree is not None else None
    out["step_mm"] = round(float(step_tree.query(c)[0]) * 1e3, 1) if step_tree is not None else None
    out["strips"] = sorted({int(k) for k in labels[near]})
    if near.any():
        out["t_s"] = round(float(np.median(res.points.t[near])), 1)
        out["sigma_n_mm"] = round(float(np.median(res.points.sigma_n[near])) * 1e3, 2)
    if (near & tested).any():
        out["s_ref_mm"] = round(float(np.median(det["s_ref_pt_m"][near & tested])) * 1e3, 3)
        # rings of the radius: measured residual against the closed form (its mean over the ring's points)
        prof = []
        h = d.rim_frac * d.depth_m
        for a, b in ((0, 0.5), (0.5, 0.8), (0.8, 1.0), (1.0, 1.5), (1.5, 2.0)):
            m = (rr >= a * R) & (rr < b * R) & tested
            if m.any():
                model = crater_height(rr[m], d.size_m, d.depth_m, h) if d.kind == "crater" else d.height(u[m], v[m])
                prof.append(f"{a:g}-{b:g}R n={int(m.sum())} {np.mean(r[m]) * 1e3:+.2f}/{np.mean(model) * 1e3:+.2f}")
        out["rings_meas/true_mm"] = prof
        m = near & tested
        n, mu, lod, sb = _bins(res.points.cp_T[m], r[m], sigma_pt, det["s_ref_pt_m"][m])
        sig = (n >= 3) & (np.abs(mu) > lod) & (np.sign(mu) == np.sign(d.depth_m) * -1)
        out["bins"] = int(len(n))
        out["bins_n3"] = int((n >= 3).sum())
        out["bins_sig"] = int(sig.sum())
        out["lod_mm"] = round(float(np.median(lod[n >= 3])) * 1e3, 3) if (n >= 3).any() else None
        if sig.any():
            N = n[sig].sum()
            mm = float((n[sig] * mu[sig]).sum() / N)
            s = float((n[sig] * sb[sig]).sum() / N)
            out["z_sig_bins"] = round(abs(mm) / math.sqrt(sigma_pt**2 / N + s**2), 1)
            out["mean_sig_mm"] = round(mm * 1e3, 3)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument("variant", nargs="?", default="-")
    ap.add_argument("--min-size", type=float, default=3.0, help="defects from this size [mm]")
    ap.add_argument("--min-depth", type=float, default=0.5, help="and this depth [mm]")
    a = ap.parse_args()
    from evnav.inspection.detect import CREASE_DEG, step_cells
    from evnav.inspection.factory import inspection_params, inspection_region, strip_starts
    from evnav.inspection.files import read_points_npz
    from evnav.inspection.product import build_product, context_features
    from evnav.inspection.strips import strip_labels
    from evnav.sim.build import build
    from evnav.sim.inspection_score import match
    from evnav.sim.run import score

    saved = json.loads((a.folder / "summary.json").read_text())
    cfg = st._config(saved.get("scenario", "survey-patch"), saved["seed"], {})
    setup = build(cfg)
    pts, n_prof, n_unpl = read_points_npz(a.folder / "points.npz")
    starts = strip_starts(json.loads((a.folder / "pieces.json").read_text()))
    p = st._variant(inspection_params(cfg.inspection, (setup.rig.range_min_m, setup.rig.range_max_m)), a.variant)
    res = build_product(setup.model, p, inspection_region(cfg.survey.region), pts, n_prof, n_unpl, starts,
                        keep_detail=True)
    s = score(res, setup.asbuilt, setup.damage)
    print(json.dumps({k: s[k] for k in ("true_positives", "false_alarms_n", "false_alarms_per_m2", "depth_err_rms_mm")}),
          "sigma_ref", res.summary["reference_sigma_mm"], "sigma_pt", res.summary["point_sigma_mm"])
    with np.load(a.folder / "poses.npz") as z:
        poses = {k: z[k] for k in z.files}
    x_true = true_points(pts.pts_T, pts.t, poses)  # the points as placed (the product's corrections keep their order)
    r = res.detail["residual_m"]
    tested = np.isfinite(r)
    labels = strip_labels(res.points.t, starts) if starts else np.zeros(res.points.n, int)
    g = res.grid
    feats = g.centre_T[g.crease_deg > CREASE_DEG]
    if p.features_all_faces:
        feats = np.vstack([feats, context_features(setup.model, g, p)])
    feat_tree = cKDTree(feats) if len(feats) else None
    stp = step_cells(g, p.step_min_m)
    step_tree = cKDTree(g.centre_T[stp]) if stp.any() else None
    sigma_pt = res.summary["point_sigma_mm"] * 1e-3
    dets = res.detections
    det_T = np.array([x.centre_T for x in dets]) if dets else np.zeros((0, 3))
    tru_T = np.array([d.centre_T for d in setup.damage])
    pairs = match(det_T, tru_T, np.array([d.size_m * 1e3 for d in setup.damage]))
    hit_of = {j: i for i, j in pairs}
    print(f"\n# defects >= {a.min_size:g} mm, >= {a.min_depth:g} mm deep")
    for j, d in enumerate(setup.damage):
        if d.size_m * 1e3 < a.min_size or abs(d.depth_m) * 1e3 < a.min_depth:
            continue
        rep = defect_report(d, res, x_true, r, tested, sigma_pt, labels, feat_tree, step_tree)
        if j in hit_of:
            k = dets[hit_of[j]]
            rep["found"] = f"depth {k.depth_mm:.2f} size {k.size_mm:.1f} conf {k.confidence:.4f}"
        print("HIT " if j in hit_of else "MISS", j, json.dumps(rep))
    print("\n# false alarms")
    matched = {i for i, _ in pairs}
    pt_tree = cKDTree(res.points.cp_T)
    for i, k in enumerate(dets):
        if i in matched:
            continue
        c = k.centre_T
        near = pt_tree.query_ball_point(c, max(0.5 * k.size_mm * 1e-3, 0.002))
        lab = labels[near]
        tt = res.points.t[near]
        z = float(math.sqrt(2.0) * erfinv(min(k.confidence, 1 - 1e-16)))
        t0 = [starts[int(b)] for b in np.unique(lab)] if starts else [0.0]
        print("FA", i, json.dumps({
            "x_T": [round(float(x), 4) for x in c], "depth_mm": round(k.depth_mm, 3), "size_mm": round(k.size_mm, 1),
            "z": round(z, 1), "n_pts": k.n_points, "n_bins": k.n_bins,
            "feature_mm": round(float(feat_tree.query(c)[0]) * 1e3, 1) if feat_tree is not None else None,
            "step_mm": round(float(step_tree.query(c)[0]) * 1e3, 1) if step_tree is not None else None,
            "strips": {int(b): int((lab == b).sum()) for b in np.unique(lab)},
            "t_s": [round(float(tt.min()), 1), round(float(tt.max()), 1)] if len(tt) else None,
            "t_in_strip_s": [round(float(tt.min()) - x, 1) for x in t0] if len(tt) else None,
            "nearest_truth_mm": round(float(np.min(np.linalg.norm(tru_T - c, axis=1))) * 1e3, 1),
        }))


if __name__ == "__main__":
    main()
