"""A small campaign on a dask LocalCluster: gathered summary, figures, a failed task reported."""

import h5py
import numpy as np
import pytest

from mhwarp.campaign import run_campaign

SMALL = dict(layers=2, record_every_strain=0.0005, checkpoint_every_strain=0.002, frame_every_strain=0.002,
             output_vtk=False, generation_friction=0.0, pore_filling_saturation=0.3)


def test_campaign_gathers_results_and_reports_failures(tmp_path, device):
    summaries, failures = run_campaign(
        None, tmp_path, saturations=[0.0, 0.24], pressures=[0.5e6, 1.0e6], workers=2, device=device,
        particle_count=150, final_axial_strain=0.004, log=None, overrides=SMALL,
        run_overrides={"S00_p0.5MPa": {"consolidation_max_steps": 1000, "stress_tolerance": 1e-9}})
    assert set(summaries) == {"S00_p1MPa", "S24_p0.5MPa", "S24_p1MPa"}
    assert list(failures) == ["S00_p0.5MPa"] and "consolidation did not reach" in failures["S00_p0.5MPa"]
    table = (tmp_path / "campaign.md").read_text()
    assert "S00_p0.5MPa | 0.00 | 0.5 | 20261214 | failed" in table and "S24_p1MPa" in table
    for name in ("campaign.h5", "campaign_stress_strain.png", "campaign_strength.png"):
        assert (tmp_path / name).exists()
    with h5py.File(tmp_path / "campaign.h5", "r") as f:
        runs = f["runs"][()]
        strength = f["strength"][()]
    assert len(runs) == 4 and runs["ok"].sum() == 3
    # two confining pressures at S_Hb = 24 %: the Mohr-Coulomb line through their two peak
    # states, t = c cos(phi) + s sin(phi) with s, t the centre and radius of each circle
    bonded = strength[strength["S_Hb"] == 0.24][0]
    (s1, t1), (s2, t2) = ((0.5 * (r["sigma1_at_peak"] + r["sigma3_at_peak"]),
                           0.5 * (r["sigma1_at_peak"] - r["sigma3_at_peak"]))
                          for r in (summaries[name]["results"] for name in ("S24_p0.5MPa", "S24_p1MPa")))
    sin_phi = (t2 - t1) / (s2 - s1)
    assert bonded["friction_angle"] == pytest.approx(np.degrees(np.arcsin(sin_phi)), rel=1e-9)
    assert bonded["cohesion"] == pytest.approx((t1 - s1 * sin_phi) / np.sqrt(1 - sin_phi**2), rel=1e-9)
    assert bonded["S_H"] == np.float64(0.24) + np.float64(0.3)  # S_Hp from the scene, not a default
    assert strength[strength["S_Hb"] == 0.0][0]["S_H"] == np.float64(0.3)  # S_H = S_Hb + S_Hp without bonds too


def test_a_stopped_campaign_names_its_unfinished_runs(tmp_path):
    import argparse

    from mhwarp.cli import _resume_hint
    args = argparse.Namespace(command="campaign", output=str(tmp_path))
    assert "nothing to resume" in _resume_hint(args)
    for name in ("S00_p1MPa", "S24_p1MPa"):
        (tmp_path / name / "checkpoints").mkdir(parents=True)
    (tmp_path / "S00_p1MPa" / "summary.json").write_text("{}")
    hint = _resume_hint(args)
    assert "S24_p1MPa" in hint and "S00_p1MPa" not in hint and "--resume" in hint
    (tmp_path / "S24_p1MPa" / "summary.json").write_text("{}")
    assert "has finished" in _resume_hint(args)


def test_a_resumed_campaign_keeps_finished_runs_and_goes_on_with_the_others(tmp_path):
    """A campaign stopped with one run finished (its checkpoints removed), one in its shear (its shear checkpoint and
    outputs removed) and one never started: --resume keeps the finished run untouched,
    finishes the stopped one from its newest checkpoint to the bits of a run not stopped,
    runs the third, and writes the campaign's summary; other settings are refused."""
    import shutil

    import pytest

    from mhwarp.errors import SceneError
    matrix = dict(saturations=[0.24], pressures=[0.5e6, 1.0e6, 2.0e6], workers=1, particle_count=150,
                  final_axial_strain=0.004, log=None, overrides=SMALL)
    reference, _ = run_campaign(None, tmp_path / "reference", **matrix)
    out = tmp_path / "stopped"
    shutil.copytree(tmp_path / "reference", out)
    for name in ("campaign.md", "campaign.h5"):
        (out / name).unlink()
    stopped = out / "S24_p1MPa"
    for name in ("results.h5", "results.csv", "summary.json", "stress_strain.png", "broken_bonds.png"):
        (stopped / name).unlink()
    (stopped / "checkpoints" / "shear.h5").unlink()  # stopped in the shear: bond.h5 the newest
    shutil.rmtree(out / "S24_p2MPa")
    shutil.rmtree(out / "S24_p0.5MPa" / "checkpoints")  # a finished run kept as its results alone
    kept = (out / "S24_p0.5MPa" / "results.h5").stat().st_mtime_ns
    with pytest.raises(SceneError, match="--resume"):
        run_campaign(None, out, resume=True, overwrite=True, **matrix)
    other = dict(matrix, final_axial_strain=0.005)
    with pytest.raises(SceneError, match="other settings"):
        run_campaign(None, out, resume=True, **dict(other, pressures=[0.5e6]))
    summaries, failures = run_campaign(None, out, resume=True, **matrix)
    assert not failures and set(summaries) == set(reference)
    assert (out / "S24_p0.5MPa" / "results.h5").stat().st_mtime_ns == kept
    for name in reference:
        assert summaries[name]["results"]["peak_q"] == reference[name]["results"]["peak_q"], name
        with h5py.File(out / name / "results.h5", "r") as f, \
                h5py.File(tmp_path / "reference" / name / "results.h5", "r") as g:
            np.testing.assert_array_equal(f["observables/q/value"][()], g["observables/q/value"][()])
    assert (out / "campaign.md").exists() and (out / "campaign.h5").exists()
    # what is compared: the run's settings, not the campaign's seed count or what only writes outputs
    from mhwarp.biaxial import load_scene
    from mhwarp.campaign import check_kept
    fields = dict(SMALL, bonding_saturation=0.24, confining_stress=0.5e6, particle_count=150,
                  final_axial_strain=0.004, seed=load_scene(None).seed, seeds=1)
    kept = out / "S24_p0.5MPa"
    assert check_kept(kept, load_scene(None, **fields)) is None  # (its checkpoints were removed)
    assert check_kept(kept, load_scene(None, **dict(fields, seeds=3, frame_every_strain=0.001))) is None
    with pytest.raises(SceneError, match=r"other settings \(friction\)"):
        check_kept(kept, load_scene(None, **dict(fields, friction=0.4)))
    (kept / "summary.json").unlink()
    with pytest.raises(SceneError, match="without summary.json"):
        check_kept(kept, load_scene(None, **fields))


def test_a_batched_campaign_shears_its_runs_as_one(tmp_path, device, capsys):
    """--batched: the runs stop before their shear and shear as one batch. The run whose
    own critical step is the batch's (the stiffest) gets the results of its run alone, to
    the bit; the other shears at the batch's smaller dt (0.99 of its own here), its peak
    within 1 % of its run alone (0.02 % when this test was written)."""
    matrix = dict(saturations=[0.24], pressures=[0.5e6, 1.0e6], workers=2, device=device, particle_count=150,
                  final_axial_strain=0.004, log=None, overrides=SMALL)
    alone, failures = run_campaign(None, tmp_path / "alone", **matrix)
    assert not failures
    batched, failures = run_campaign(None, tmp_path / "batched", batched=True, **matrix)
    assert not failures and set(batched) == set(alone)
    dts = {name: s["shear"]["dt"] for name, s in batched.items()}
    assert len(set(dts.values())) == 1  # one dt for the batch
    same = [name for name in alone if alone[name]["shear"]["dt"] == dts[name]]
    assert len(same) == 1
    for name in alone:
        a, b = alone[name], batched[name]
        assert b["shear"]["batch"]["members"] == 2 and b["shear"]["batch"]["particles"] == 300
        if name in same:
            assert a["results"] == b["results"]
            assert a["shear"]["unbalanced_force_ratio_mean"] == b["shear"]["unbalanced_force_ratio_mean"]
        else:
            assert b["shear"]["dt"] < a["shear"]["dt"]
            assert abs(b["results"]["peak_q"] / a["results"]["peak_q"] - 1) < 0.01
        assert (tmp_path / "batched" / name / "summary.json").exists()
        assert (tmp_path / "batched" / name / "results.h5").exists()
    assert "S24_p1MPa" in (tmp_path / "batched" / "campaign.md").read_text()
    assert "peak q" not in capsys.readouterr().out  # log=None: the campaign says nothing


def test_a_batched_campaign_needs_runs_that_bond_then_shear(tmp_path):
    import pytest

    from mhwarp.errors import SceneError
    with pytest.raises(SceneError, match="bond, shear"):
        run_campaign(None, tmp_path, saturations=[0.24], pressures=[1e6], workers=1, particle_count=150,
                     log=None, overrides=dict(SMALL, stages=["generate", "consolidate", "shear"]), batched=True)
    assert not (tmp_path / "campaign.md").exists()


def test_a_batched_campaign_refuses_runs_it_cannot_batch_before_starting(tmp_path):
    import pytest

    from mhwarp.errors import SceneError
    with pytest.raises(SceneError, match=r"contact.friction.*run S24_p0.5MPa has 0.3 where run S24_p1MPa"):
        run_campaign(None, tmp_path, saturations=[0.24], pressures=[1e6, 0.5e6], workers=1, particle_count=150,
                     log=None, overrides=SMALL, run_overrides={"S24_p0.5MPa": {"friction": 0.3}}, batched=True)
    with pytest.raises(SceneError, match="shear.strain_rate"):
        run_campaign(None, tmp_path, saturations=[0.24], pressures=[1e6, 0.5e6], workers=1, particle_count=150,
                     log=None, overrides=SMALL, run_overrides={"S24_p0.5MPa": {"strain_rate": 0.02}}, batched=True)
    with pytest.raises(SceneError, match="contact.rolling_coefficient"):  # a law part in one run only
        run_campaign(None, tmp_path, saturations=[0.24], pressures=[1e6, 0.5e6], workers=1, particle_count=150,
                     log=None, overrides=SMALL, run_overrides={"S24_p0.5MPa": {"rolling_coefficient": 0.1}},
                     batched=True)
    assert not (tmp_path / "campaign.md").exists() and not list(tmp_path.glob("S24*"))


def test_a_campaign_shares_the_cores_between_workers_and_threads():
    """workers x threads fill the cores by default and no more; a given count is kept and
    the other fills the cores; more workers than runs are not started; a GPU's runs use
    one CPU thread each."""
    from mhwarp.campaign import share_cores
    assert share_cores(None, None, 12, "cpu", cores=2)[:2] == (2, 1)
    assert share_cores(None, None, 1, "cpu", cores=16)[:2] == (1, 16)
    assert share_cores(None, None, 3, "cpu", cores=16)[:2] == (3, 5)
    assert share_cores(4, None, 12, "cpu", cores=16)[:2] == (4, 4)
    assert share_cores(None, 3, 12, "cpu", cores=16)[:2] == (5, 3)
    assert share_cores(10000, None, 12, "cpu", cores=2)[:2] == (12, 1)
    workers, threads, note = share_cores(4, 8, 12, "cpu", cores=16)
    assert (workers, threads) == (4, 8) and "oversubscribed" in note
    assert share_cores(None, None, 12, "cuda:0", cores=16)[:2] == (12, 1)
    assert "2 workers x 1 thread a run on 2 cores" in share_cores(None, None, 12, "cpu", cores=2)[2]


def test_a_campaign_refuses_bad_options_in_one_line_before_any_run(tmp_path, capsys):
    """Each bad option: rc 2, one line naming the option and the fix, nothing written."""
    from mhwarp.cli import main
    cases = {("--workers", "-1"): "--workers", ("--saturations", "nan"): "--saturations",
             ("--pressures", "-1e6"): "confining_stress", ("--scheduler", "banana"): "--scheduler",
             ("--scheduler", "tcp://127.0.0.1:1"): "--scheduler", ("--seeds", "0"): "--seeds"}
    for (flag, value), named in cases.items():
        out = tmp_path / f"c{abs(hash((flag, value)))}"
        assert main(["campaign", flag, value, "--particles", "200", "--output", str(out)]) == 2, (flag, value)
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and named in err[0] and ("Fix" in err[0] or "give" in err[0]), (flag, value, err)
        assert not (out / "campaign.md").exists() and not list(out.glob("S*"))
