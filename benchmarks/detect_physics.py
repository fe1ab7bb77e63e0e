"""What the sensor and the poses allow: a small crater's signal against the point noise, the profile-to-profile
pose jitter along the normal and the reference's error, on a flight saved by ``strip_trade.py fly``.

World side (reads the flight's true poses, ``poses.npz``): each placed point's error along its model normal is
``e = (x_placed - x_true) . n`` (:func:`detect_diagnosis.true_points`). Per profile its mean (the profile's
normal offset) and its slope across the swath (the roll's share); the offsets high-passed at a scale
``L`` (less their centred running mean over ``L`` of track within a strip) are the jitter a reference of
that scale cannot take out. Then, for a crater of diameter ``D`` and depth ``d`` (the closed form of
:func:`evnav.sim.defects.crater_height`): the points in its bowl at the flight's sampling, the bowl's mean
depth, and the cluster's z against each error source; the z a detection needs at ``fa_per_m2`` false
alarms per m² of independent bowl-sized tests (one-sided Gaussian tail), and the z POD 0.95 needs above it.

Usage: ``python benchmarks/detect_physics.py runs/s1``.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
from scipy.special import ndtri

from detect_diagnosis import true_points


def running_mean(x: np.ndarray, w: int) -> np.ndarray:
    """Centred running mean over ``w`` samples (shorter at the ends)."""
    c = np.concatenate([[0.0], np.cumsum(x)])
    i = np.arange(len(x))
    lo, hi = np.maximum(i - w // 2, 0), np.minimum(i + w // 2 + 1, len(x))
    return (c[hi] - c[lo]) / (hi - lo)


def along_profile(pts_T: np.ndarray, inv: np.ndarray, n: int) -> np.ndarray:
    """Each point's signed distance [m] from its profile's centroid along the profile's principal direction,
    oriented as the profiles' common one (``inv`` the profile index of each point, ``n`` profiles)."""
    cnt = np.maximum(np.bincount(inv, minlength=n), 1).astype(float)
    c = np.stack([np.bincount(inv, pts_T[:, k], n) for k in range(3)], 1) / cnt[:, None]
    d = pts_T - c[inv]
    S = np.empty((n, 3, 3))
    for i in range(3):
        for j in range(i, 3):
            S[:, i, j] = S[:, j, i] = np.bincount(inv, d[:, i] * d[:, j], n)
    u = np.linalg.eigh(S)[1][:, :, -1]  # the largest eigenvalue's vector: the stripe's direction
    ref = np.linalg.eigh(S.sum(axis=0))[1][:, -1]  # one sign for all: the slopes of a series compare
    u *= np.where(u @ ref < 0.0, -1.0, 1.0)[:, None]
    return np.einsum("ij,ij->i", d, u[inv])


def bowl(D: float, d: float, rim_frac: float = 0.2) -> tuple[float, float]:
    """Radius [m] where a crater's bowl crosses the original surface and its mean depth [m] inside it:
    ``z = -d + (d + h) (r/R)^2`` is 0 at ``r0 = R sqrt(d / (d + h))``; over the disc ``r < r0`` its mean is
    ``-d + (d + h) r0^2 / (2 R^2) = -d / 2``."""
    R = 0.5 * D
    return R * math.sqrt(d / (d * (1.0 + rim_frac))), 0.5 * d


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument("--fa-per-m2", type=float, default=0.1)
    a = ap.parse_args()
    from evnav.inspection.factory import strip_starts
    from evnav.inspection.files import read_points_npz
    from evnav.inspection.strips import strip_labels

    pts, _, _ = read_points_npz(a.folder / "points.npz")
    with np.load(a.folder / "poses.npz") as z:
        poses = {k: z[k] for k in z.files}
    starts = strip_starts(json.loads((a.folder / "pieces.json").read_text()))
    # the strips' own points (the approach and the turns left out: the first 5 s of each strip too)
    lab = strip_labels(pts.t, starts)
    t0 = np.asarray(starts)[lab]
    keep = (pts.t >= t0 + 5.0) & (pts.sigma_n < 0.005)
    x_true = true_points(pts.pts_T[keep], pts.t[keep], poses)
    e = np.einsum("ij,ij->i", pts.pts_T[keep] - x_true, pts.normal_T[keep])
    t, lab = pts.t[keep], lab[keep]
    tp, inv = np.unique(t, return_inverse=True)
    n_p = np.bincount(inv).astype(float)
    off = np.bincount(inv, e) / n_p
    # the slope across: e against the point's distance from its profile's centroid along the profile
    s = along_profile(pts.pts_T[keep], inv, len(tp))
    slope = np.bincount(inv, s * (e - off[inv])) / np.maximum(np.bincount(inv, s * s), 1e-30)
    fit = e - off[inv] - slope[inv] * s
    plab = lab[np.searchsorted(t, tp)]
    dt = float(np.median(np.diff(tp)))
    speed = 0.03
    print(f"profiles {len(tp)} ({dt * 1e3:.1f} ms apart, {speed * dt * 1e3:.2f} mm at 3 cm/s), "
          f"points per profile {np.median(n_p):.0f}; swath {np.ptp(s[inv == len(tp) // 2]) * 1e3:.0f} mm")
    print(f"normal error of the placed points: RMS {np.sqrt(np.mean(e**2)) * 1e3:.3f} mm; per profile offset RMS "
          f"{np.sqrt(np.mean(off**2)) * 1e3:.3f} mm, slope RMS {np.sqrt(np.mean(slope**2)) * 1e6:.1f} urad, "
          f"after offset and slope {np.sqrt(np.mean(fit**2)) * 1e3:.4f} mm (the pose's share within a profile)")
    rows = {}
    for L_mm in (3, 10, 30, 60, 120):
        w = max(1, int(round(L_mm * 1e-3 / (speed * dt))))
        hp = np.concatenate([off[plab == k] - running_mean(off[plab == k], w) for k in np.unique(plab)])
        hs = np.concatenate([slope[plab == k] - running_mean(slope[plab == k], w) for k in np.unique(plab)])
        rows[L_mm] = float(np.sqrt(np.mean(hp**2)))
        rs = 1.4826 * float(np.median(np.abs(hs)))  # robust: a few short profiles (a rail, an edge) fit badly
        print(f"  offsets high-passed at {L_mm:4d} mm ({w:4d} profiles): RMS {rows[L_mm] * 1e3:.4f} mm "
              f"(robust {1.4826 * np.median(np.abs(hp)) * 1e3:.4f}); slopes RMS {np.sqrt(np.mean(hs**2)) * 1e6:.1f} "
              f"urad, robust {rs * 1e6:.1f} urad (x 49 mm, the swath's edge: {rs * 0.049 * 1e3:.4f} mm)")
    d1 = np.concatenate([np.diff(off[plab == k]) for k in np.unique(plab)])
    sj = float(np.sqrt(np.mean(d1**2) / 2))
    print(f"  profile-to-profile: RMS of first differences / sqrt 2 = {sj * 1e3:.4f} mm")
    # a crater's signal and its noise
    pitch_across = np.ptp(s[inv == len(tp) // 2]) / max(np.median(n_p) - 1, 1)
    sigma_pt = 0.0625e-3
    n_tests = 1.0 / (math.pi * (1.5e-3 * math.sqrt(1 / 1.2)) ** 2)
    z_fa = float(-ndtri(a.fa_per_m2 / n_tests))
    print(f"\nsampling {pitch_across * 1e3:.3f} mm across x {speed * dt * 1e3:.2f} mm along; point noise "
          f"{sigma_pt * 1e3:.4f} mm (the stripe's 0.1 px); bowl-sized tests per m2 {n_tests:.3g}: "
          f"{a.fa_per_m2} FA/m2 needs z >= {z_fa:.2f}, POD 0.95 needs an expected z >= {z_fa + 1.645:.2f}")
    for D_mm, d_mm in ((2.5, 0.5), (3.0, 0.5), (3.0, 0.6), (4.0, 0.7), (5.0, 0.8)):
        r0, m = bowl(D_mm * 1e-3, d_mm * 1e-3)
        N = math.pi * r0**2 / (pitch_across * speed * dt)
        k = max(1.0, 2 * r0 / (speed * dt))  # profiles across the bowl
        s_noise = sigma_pt / math.sqrt(N)
        s_jit = rows[10] / math.sqrt(k)
        print(f"  crater {D_mm} x {d_mm} mm: bowl r0 {r0 * 1e3:.2f} mm, {N:.0f} points on {k:.1f} profiles, mean "
              f"depth {m * 1e3:.3f} mm; z against the noise alone {m / s_noise:.1f}, with the 10 mm jitter "
              f"{m / math.hypot(s_noise, s_jit):.1f}; the reference error that leaves z = {z_fa + 1.645:.1f}: "
              f"{math.sqrt(max((m / (z_fa + 1.645)) ** 2 - s_noise**2 - s_jit**2, 0)) * 1e3:.4f} mm")


if __name__ == "__main__":
    main()
