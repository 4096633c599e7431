"""Replicate specimens: statistics over seeds (mhwarp.biaxial.ensemble) against closed forms
and Monte Carlo, and a campaign of two seeds per (S_Hb, sigma3)."""

import math

import h5py
import numpy as np
import pytest

from mhwarp.biaxial.ensemble import judge, mean_difference, mohr_coulomb_fit, secant_angle, spread


def test_spread_of_one_specimen_is_undefined_not_zero():
    one = spread([2.5e6])
    assert one["n"] == 1 and one["mean"] == 2.5e6 and math.isnan(one["std"]) and math.isnan(one["sem"])
    s = spread([1.0, 2.0, 4.0, float("nan")])  # NaN (a run that did not reach the strain) is left out
    assert s["n"] == 3 and s["min"] == 1.0 and s["max"] == 4.0
    assert s["std"] == pytest.approx(math.sqrt(((1 - 7 / 3) ** 2 + (2 - 7 / 3) ** 2 + (4 - 7 / 3) ** 2) / 2))
    assert s["sem"] == pytest.approx(s["std"] / math.sqrt(3))


def test_secant_angle_of_a_cohesionless_state():
    # sigma1 / sigma3 = (1 + sin phi) / (1 - sin phi) for c = 0
    phi = math.radians(30.0)
    assert secant_angle(1.0e6, 1.0e6 * (1 + math.sin(phi)) / (1 - math.sin(phi))) == pytest.approx(30.0)


def test_pooled_fit_recovers_c_phi_and_their_standard_errors():
    """Peak states on a known envelope (c = 0.8 MPa, phi = 20 deg) at 0.5, 1 and 2 MPa, five
    seeds each, with noise of 40 kPa on (s1 - s3)/2: over 3,000 synthetic ensembles the
    fits' bias is below a quarter of their scatter (c and phi are nonlinear in the least
    squares' coefficients: a second-order bias remains), and the standard errors the fit
    reports match the scatter of the fitted c and phi within 8 % (the sampling error of a
    standard deviation over 3,000 draws is 1.3 %; the delta method's bias at this noise is
    below 1 %)."""
    rng = np.random.default_rng(7)
    c, phi = 0.8e6, math.radians(20.0)
    sigma3 = np.repeat([0.5e6, 1.0e6, 2.0e6], 5)
    fits = []
    for _ in range(3000):
        # t = c cos(phi) + s sin(phi) with s = sigma3 + t: t = (c cos + sigma3 sin) / (1 - sin)
        t = (c * math.cos(phi) + sigma3 * math.sin(phi)) / (1 - math.sin(phi)) + rng.normal(0.0, 4.0e4, sigma3.size)
        fits.append(mohr_coulomb_fit(sigma3, sigma3 + 2 * t))
    cs = np.array([f["cohesion"] for f in fits])
    phis = np.array([f["friction_angle"] for f in fits])
    assert abs(cs.mean() - c) < 0.25 * cs.std() and abs(phis.mean() - 20.0) < 0.25 * phis.std()
    assert np.mean([f["se_cohesion"] for f in fits]) == pytest.approx(cs.std(), rel=0.08)
    assert np.mean([f["se_friction_angle"] for f in fits]) == pytest.approx(phis.std(), rel=0.08)
    # exact states: the envelope itself, with zero standard errors
    exact = mohr_coulomb_fit(sigma3[::5], sigma3[::5] + 2 * (c * math.cos(phi) + sigma3[::5] * math.sin(phi))
                             / (1 - math.sin(phi)))
    assert exact["cohesion"] == pytest.approx(c) and exact["friction_angle"] == pytest.approx(20.0)
    assert exact["se_cohesion"] == pytest.approx(0.0, abs=1e-3) and exact["points"] == 3
    two = mohr_coulomb_fit([0.5e6, 1e6], [2.0e6, 3.0e6])  # no degree of freedom left: no error
    assert math.isnan(two["se_cohesion"]) and math.isnan(two["se_friction_angle"])


def test_paired_and_unpaired_differences():
    a = {1: 10.0, 2: 12.0, 3: 11.0}
    b = {1: 9.0, 2: 11.5, 3: 10.0, 4: 30.0}  # seed 4 has no partner: left out when paired
    d = mean_difference(a, b, paired=True)
    diffs = [1.0, 0.5, 1.0]
    assert d["n"] == 3 and d["delta"] == pytest.approx(np.mean(diffs))
    assert d["se"] == pytest.approx(np.std(diffs, ddof=1) / math.sqrt(3))
    assert d["reference_mean"] == pytest.approx(np.mean([9.0, 11.5, 10.0]))
    u = mean_difference(a, b, paired=False)
    assert u["delta"] == pytest.approx(11.0 - np.mean(list(b.values())))
    assert u["se"] == pytest.approx(math.sqrt(np.var(list(a.values()), ddof=1) / 3 +
                                              np.var(list(b.values()), ddof=1) / 4))


def test_the_verdict_needs_the_change_resolved_against_the_tolerance():
    assert judge(0.005, 0.002, 0.02, 3) == ("converged", None)
    assert judge(-0.05, 0.01, 0.02, 3) == ("not converged", None)
    verdict, seeds = judge(0.015, 0.005, 0.02, 3)  # 0.015 + 2 * 0.005 > 0.02: open
    assert verdict == "not resolved" and seeds == math.ceil(3 * (2 * 0.005 / 0.005) ** 2)
    # with the seeds asked for, the same per-seed scatter resolves it (|d| + 2 se = tolerance)
    assert 0.015 + 2 * 0.005 * math.sqrt(3 / seeds) <= 0.02 + 1e-12
    assert judge(0.01, float("nan"), 0.02, 1) == ("not resolved", None)  # one seed: no standard error


def test_a_campaign_of_two_seeds_reports_both_specimens_and_their_spread(tmp_path, device):
    """--seeds 2: two specimens per (S_Hb, sigma3), each written as a run; the tables carry
    mean, standard deviation and range over them; the same seed run again alone gives the
    same numbers (zero spread between two runs of one seed), another seed does not."""
    from mhwarp.biaxial import Pipeline, load_scene
    from mhwarp.biaxial.analysis import run_observables
    from mhwarp.campaign import run_campaign
    from mhwarp.cli import main

    from test_campaign import SMALL

    summaries, failures = run_campaign(None, tmp_path / "c", saturations=[0.24], pressures=[0.5e6, 1.0e6], workers=2,
                                       device=device, particle_count=120, final_axial_strain=0.004, log=None,
                                       overrides=SMALL, seeds=2)
    seed = load_scene(None).seed
    names = {f"S24_p{p}MPa_seed{s}" for p in ("0.5", "1") for s in (seed, seed + 1)}
    assert not failures and set(summaries) == names
    for name in names:
        assert (tmp_path / "c" / name / "summary.json").exists() and (tmp_path / "c" / name / "results.h5").exists()
    with h5py.File(tmp_path / "c" / "campaign.h5", "r") as f:
        runs, over, strength = f["runs"][()], f["over_seeds"][()], f["strength"][()]
        per_seed = f["strength_per_seed"][()]
    assert sorted(runs["seed"]) == [seed, seed, seed + 1, seed + 1]
    at1 = runs[runs["sigma3"] == 1.0e6]
    row = over[over["sigma3"] == 1.0e6][0]
    assert row["peak_q_n"] == 2 and row["peak_q_std"] == pytest.approx(np.std(at1["peak_q"], ddof=1))
    assert row["peak_q_min"] == at1["peak_q"].min() and row["peak_q_max"] == at1["peak_q"].max()
    assert row["peak_q_std"] > 0  # two specimens of one scene differ
    assert len(per_seed) == 2 and strength["seeds_fitted"][0] == 2
    assert np.isfinite(strength["cohesion"][0]) and np.isfinite(strength["se_cohesion"][0])  # 4 states, 2 dof
    table = (tmp_path / "c" / "campaign.md").read_text()
    assert "2 per (S_Hb, sigma3)" in table
    assert f"{row['peak_q_mean'] / 1e6:.3f} +- {row['peak_q_std'] / 1e6:.3f}" in table
    # the seed of the first run again, alone: the same bits, so two runs of one seed have zero spread
    config = load_scene(None, particle_count=120, final_axial_strain=0.004, confining_stress=1.0e6, seed=seed,
                        bonding_saturation=0.24, **SMALL)
    again = Pipeline(config, tmp_path / "again", device=device, log=None).run()
    first = summaries[f"S24_p1MPa_seed{seed}"]
    assert again["results"] == first["results"]
    assert spread([again["results"]["peak_q"], first["results"]["peak_q"]])["std"] == 0.0
    assert again["specimens"]["count"] == 1 and "one specimen" in again["specimens"]["note"]
    assert run_observables({"axial_strain": [0.0, 0.05, 0.1], "q": [0.0, 2.0, 1.0], "volumetric_strain": [0, 0, 0],
                            "sigma1": [1, 3, 2], "sigma3": [1, 1, 1]})["q_at_10"] == 1.0
    assert main(["campaign", "--seeds", "0", "--output", str(tmp_path / "bad")]) == 2  # one line, no run
    assert not (tmp_path / "bad" / "campaign.md").exists()
