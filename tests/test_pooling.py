"""The pooled statistics of a campaign (evnav.sim.pooling; the CRB over time and the end-error reach of
benchmarks/consistency.py):
chi-square intervals against tabulated values and the Wilson–Hilferty approximation, and the pooling of
seeded chi-square samples."""

import math
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import norm

from evnav.sim import pooling as cs

sys.path.insert(0, str(Path(__file__).parent.parent / "benchmarks"))
import consistency


def _wilson_hilferty(p: float, k: float) -> float:
    """Wilson & Hilferty (1931): chi2(k) quantile ≈ k (1 - 2/(9k) + z sqrt(2/(9k)))^3."""
    z = norm.ppf(p)
    return k * (1.0 - 2.0 / (9.0 * k) + z * math.sqrt(2.0 / (9.0 * k))) ** 3


@pytest.mark.parametrize("dof, lo, hi", [(1, 0.000982, 5.024), (3, 0.2158, 9.348), (15, 6.262, 27.488),
                                         (30, 16.791, 46.979)])
def test_chi2_interval_against_the_table(dof, lo, hi):
    # Abramowitz & Stegun, Table 26.8 (percentage points of the chi-square distribution, 2.5 % and 97.5 %)
    a, b = cs.chi2_interval(dof, 0.95)
    assert a == pytest.approx(lo, rel=2e-3) and b == pytest.approx(hi, rel=2e-4)


def test_mean_interval_of_many_runs_against_wilson_hilferty():
    lo, hi = cs.mean_interval(15, 20, 0.95)  # chi2(300) / 20
    assert lo == pytest.approx(_wilson_hilferty(0.025, 300) / 20, rel=1e-4)
    assert hi == pytest.approx(_wilson_hilferty(0.975, 300) / 20, rel=1e-4)
    lo99, hi99 = cs.mean_interval(15, 20, 0.99)
    assert lo99 < lo < 15.0 < hi < hi99
    with pytest.raises(ValueError, match="dof"):
        cs.chi2_interval(0, 0.95)


def test_nees_of_consistent_runs_is_inside_and_of_overconfident_runs_outside():
    rng = np.random.default_rng(1)
    n_runs, n_t = 20, 2000
    t = np.arange(n_t) * 0.1
    nees = [rng.chisquare(15, n_t) for _ in range(n_runs)]
    s = cs.nees_statistics([t] * n_runs, nees, settle_s=10.0)
    assert s["steps"] == int(np.sum(t >= 10.0)) and s["runs"] == n_runs
    assert s["time_average_inside"] and s["time_average"] == pytest.approx(15.0, rel=0.01)
    # independent steps: the count inside is binomial(steps, 0.95); 4.5 sigma of it
    sd = math.sqrt(0.95 * 0.05 / s["steps"])
    assert abs(s["fraction_inside"] - 0.95) < 4.5 * sd
    bad = cs.nees_statistics([t] * n_runs, [1.5 * e for e in nees], settle_s=10.0)
    assert not bad["time_average_inside"] and bad["fraction_inside"] < 0.05
    with pytest.raises(ValueError, match="record times"):
        cs.nees_statistics([t, t + 0.05], nees[:2], settle_s=0.0)


def test_pooled_nis_is_the_sum_over_runs_against_chi2_of_the_summed_dof():
    rng = np.random.default_rng(2)
    runs = []
    for _ in range(20):
        dof = rng.integers(1, 7, 300)
        runs.append((rng.chisquare(dof), dof))
    s = cs.nis_statistics([np.sum(x) for x, _ in runs], [np.sum(d) for _, d in runs])
    all_x, all_d = np.concatenate([x for x, _ in runs]), np.concatenate([d for _, d in runs])
    assert s["sum"] == pytest.approx(all_x.sum(), rel=1e-12) and s["dof"] == all_d.sum()
    assert s["inside"] and s["p_value"] > 0.001
    assert s["per_dof_interval"][0] < 1.0 < s["per_dof_interval"][1]
    lo, hi = s["interval"]
    assert lo == pytest.approx(_wilson_hilferty(0.025, s["dof"]), rel=1e-5)
    assert hi == pytest.approx(_wilson_hilferty(0.975, s["dof"]), rel=1e-5)
    small = cs.nis_statistics([0.14 * s["sum"]], [s["dof"]])  # a filter far too cautious
    assert not small["inside"] and small["p_value"] < 1e-12
    assert cs.nis_statistics([s["dof"] - 2.0 / 3.0], [s["dof"]])["p_value"] == pytest.approx(1.0, abs=1e-3)  # median


def test_bias_ratios_of_unit_normal_errors_are_inside():
    rng = np.random.default_rng(3)
    r = rng.standard_normal((400, 3))
    s = cs.ratio_statistics(r)
    assert s["inside"] and all(s["inside_per_axis"])
    assert s["fraction_within_1sigma"] == pytest.approx(0.6827, abs=0.04)
    assert s["fraction_within_2sigma"] == pytest.approx(0.9545, abs=0.03)
    assert not cs.ratio_statistics(3.0 * r)["inside"]


def test_pooled_rms_of_equal_runs():
    a, b = np.full(100, 2.0), np.full(100, 4.0)  # two runs of constant error
    assert cs.pooled_rms([np.sqrt(np.mean(a**2)), np.sqrt(np.mean(b**2))]) == pytest.approx(
        np.sqrt(np.mean(np.concatenate([a, b]) ** 2)))


def test_over_time_is_the_rms_over_runs_every_second():
    t = (np.arange(50) + 1) * 0.1
    runs = [{"t": t, **{k: np.full((50, 3), v) for k in ("crb_pos_O", "pos_err_O", "crb_att_B", "att_err_B")}}
            for v in (1.0, 7.0)]
    o = consistency.over_time(runs, every_s=1.0)
    np.testing.assert_allclose(o["t"], np.arange(1, 6), atol=1e-12)
    np.testing.assert_allclose(o["pos_err_O"], np.full((5, 3), 5.0))  # sqrt((1 + 49) / 2)
    np.testing.assert_allclose(o["att_err_B"], np.full((5, 3), np.degrees(5.0)))


def test_end_reach_against_the_chi_distribution():
    """A bound of 1 mm per axis puts 3 mm (3 sigma of the 3-D norm's chi with 3 dof) within reach of
    P(chi_3 <= 3) = 0.9707 of the runs; a bound of 10 mm per axis, P(chi_3 <= 0.3) = 0.0070."""
    runs = [{"end_crb_shape_pos_var": np.full(3, 1e-6), "end_err_m": 0.002},
            {"end_crb_shape_pos_var": np.full(3, 1e-4), "end_err_m": 0.004}]
    e = consistency.end_reach(runs, 3e-3)
    assert e["expected_within_at_bound"] == pytest.approx(0.9707 + 0.0070, abs=3e-3)
    assert e["p_all"] == pytest.approx(0.9707 * 0.0070, rel=0.1)
    assert e["achieved_within"] == 1 and e["runs"] == 2
    assert e["crb_shape_end_rms_m"] == pytest.approx(np.sqrt((3e-6 + 3e-4) / 2))
    assert e["err_end_rms_m"] == pytest.approx(np.sqrt((0.002**2 + 0.004**2) / 2))


def test_binned_nis_against_the_chi2_of_each_bin():
    rng = np.random.default_rng(4)
    t = rng.uniform(0.0, 100.0, 4000)
    dof = rng.integers(1, 7, t.size)
    nis = rng.chisquare(dof)
    b = cs.nis_over_time(t, nis, dof, bin_s=10.0, t_end=100.0)
    assert len(b["t"]) == 10 and b["t"][0] == 5.0
    in_first = t < 10.0
    assert b["dof"][0] == dof[in_first].sum()
    assert b["per_dof"][0] == pytest.approx(nis[in_first].sum() / dof[in_first].sum())
    assert b["lo"][0] == pytest.approx(_wilson_hilferty(0.025, b["dof"][0]) / b["dof"][0], rel=1e-4)
    inside = [lo <= v <= hi for v, lo, hi in zip(b["per_dof"], b["lo"], b["hi"])]
    assert sum(inside) >= 8  # 95 % each: 10 of 10 expected, 8 at binomial 1 % odds
    empty = cs.nis_over_time([5.0], [2.0], [2], bin_s=10.0, t_end=30.0)
    assert empty["dof"] == [2, 0, 0] and math.isnan(empty["per_dof"][1])
