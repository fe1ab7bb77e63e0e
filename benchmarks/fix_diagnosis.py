"""Every pose update of one run against the truth: which fix took the filter's σ, and why (issue 13).

A diagnosis (it reads the truth; the navigator never does). Flies one scenario with
``evnav.nav.eskf._pose_update`` and ``evnav.nav.navigator.scan_fix`` wrapped, then prints, for each
fused fix in ``--t0``..``--t1`` [s]: acquired or not, its dof and NIS, the σ of the attitude axis
``--axis`` (roll, pitch or yaw about x_B, y_B, z_B; pitch by default) before it and before the next fix,
that axis's error; and for each row of the update, its innovation ``y`` [mm], the
predicted spread ``sqrt(S)`` split into the pose part and the assembly-sensitivity part (``fix.sens``,
``nav/assembly_error.py``) [mm], the noise ``sqrt(R)`` [mm], and the sensitivity's and the pose's
parts of ``H`` times the true error state (what the model says the innovation should be) [mm].
Usage: ``python benchmarks/fix_diagnosis.py bad-start --seed 23 --seconds 20 --t0 12 --t1 16``
(``docs/results.md`` sec. 11.2).
"""

from __future__ import annotations

import argparse

import numpy as np

from evnav.messages import IDX_TH, IDX_V
from evnav.nav import eskf, navigator
from evnav.nav.strapdown import NominalState
from evnav.nav.updates import error_state, scaled_directions
from evnav.sim.run import resolve_scenario, run

AXES = ("roll", "pitch", "yaw")


def fly(scenario: str, seed: int, seconds: float) -> tuple[list, dict, dict]:
    """``(updates, outcomes, truth)``: every ``_pose_update`` call ``(prior, P, fix, report, kwargs)``,
    the scan outcomes' ``extra`` by reference time, and the logged truth channel."""
    ups, outs = [], {}
    pose_update, scan_fix = eskf._pose_update, navigator.scan_fix

    def update(nominal, P, fix, *a, **k):
        r = pose_update(nominal, P, fix, *a, **k)
        ups.append((nominal, P.copy(), fix, r[2], k))
        return r

    def scan(model, profiles, poses, x, *a, **k):
        o = scan_fix(model, profiles, poses, x, *a, **k)
        outs[round(x.t, 6)] = o.extra
        return o

    eskf._pose_update, navigator.scan_fix = update, scan
    try:
        res = run(resolve_scenario(scenario, {"seed": seed, "duration_s": seconds}), write=False)
    finally:
        eskf._pose_update, navigator.scan_fix = pose_update, scan_fix
    tr = res.log["truth"]
    return ups, outs, {k: np.asarray(tr[k]) for k in ("t", "p_O", "v_O", "q_OB", "b_a", "b_g")}


def truth_at(tr: dict, t: float) -> NominalState:
    """The logged truth (10 Hz) interpolated to ``t`` [s] (the attitude by normalised lerp)."""
    i = min(max(int(np.searchsorted(tr["t"], t)), 1), len(tr["t"]) - 1)
    a = (t - tr["t"][i - 1]) / (tr["t"][i] - tr["t"][i - 1])

    def f(k):
        return tr[k][i - 1] + a * (tr[k][i] - tr[k][i - 1])

    q = f("q_OB")
    return NominalState(t, f("p_O"), f("v_O"), q / np.linalg.norm(q), f("b_a"), f("b_g"))


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("scenario", nargs="?", default="bad-start")
    ap.add_argument("--seed", type=int, default=23)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--t0", type=float, default=0.0)
    ap.add_argument("--t1", type=float, default=np.inf)
    ap.add_argument("--axis", choices=AXES, default="pitch")
    a = ap.parse_args(argv)
    ups, outs, tr = fly(a.scenario, a.seed, a.seconds)
    k_ax = IDX_TH.start + AXES.index(a.axis)
    for j, (nominal, P, fix, rep, kw) in enumerate(ups):
        t = nominal.t
        if not (a.t0 <= t <= a.t1) or "H" not in rep:
            continue
        nxt = ups[j + 1][1] if j + 1 < len(ups) else P
        dx = error_state(nominal, truth_at(tr, t))
        ex = outs.get(round(t, 6), {})
        print(f"t={t:6.2f} acquired={bool(ex.get('acquired'))} dof={rep['dof']} NIS={rep['nis']:.3g} "
              f"accepted={rep['accepted']} {a.axis} σ {np.degrees(np.sqrt(P[k_ax, k_ax])):.3f} -> "
              f"{np.degrees(np.sqrt(nxt[k_ax, k_ax])):.3f} deg, error {np.degrees(-dx[k_ax]):+.3f} deg")
        H, y, S = rep["H"], rep["y"], rep["S"]
        R = S - H @ P @ H.T
        d, lam, V = scaled_directions(fix.info, kw.get("info_rot_scale_m", 0.5))
        U = V[:, lam >= kw.get("info_eig_min", 100.0)].T * d
        for k in range(len(y)):
            u = U[int(np.argmin(np.abs(U[:, :3] - H[k, :3]).sum(axis=1)))]  # the row's direction
            hs = np.zeros(H.shape[1])
            if fix.sens is not None:
                us = u @ fix.sens
                hs[IDX_V], hs[IDX_TH] = us[:3], us[3:]
            hp = H[k] - hs
            print(f"   row {k}: y {y[k] * 1e3:+8.3f}  sqrt(S) {np.sqrt(S[k, k]) * 1e3:8.3f} (pose "
                  f"{np.sqrt(hp @ P @ hp) * 1e3:7.3f}, sensitivity {np.sqrt(hs @ P @ hs) * 1e3:7.3f})  sqrt(R) "
                  f"{np.sqrt(R[k, k]) * 1e3:6.3f}  true: sensitivity {hs[:15] @ dx[:15] * 1e3:+8.3f}, pose "
                  f"{hp[:15] @ dx[:15] * 1e3:+8.3f} mm")


if __name__ == "__main__":
    main()
