"""The biaxial pipeline end to end on a small specimen, scene-file validation, resume."""


import math

import h5py
import numpy as np
import pytest

import mhwarp
from independent import bond_area_by_count, love_stress, resultant_ratio, void_ratio_by_count
from mhwarp.biaxial.analysis import mohr_coulomb, summarize_run
from mhwarp.biaxial.pipeline import Pipeline, resume
from mhwarp.errors import SceneError
from mhwarp.biaxial.schema import DEFAULT_SCENE, config_from_toml, load_scene
from mhwarp.io.vtp import read_pvd

SMALL = dict(particle_count=150, layers=2, final_axial_strain=0.004, record_every_strain=0.0005,
             checkpoint_every_strain=0.002, frame_every_strain=0.002)


@pytest.fixture(scope="module")
def small_run(tmp_path_factory, module_device):
    out = tmp_path_factory.mktemp("biaxial")
    config = load_scene(None, **SMALL)
    summary = Pipeline(config, out, device=module_device, log=None).run()
    return config, out, summary


@pytest.fixture(scope="module")
def unbonded_run(tmp_path_factory, module_device):
    """small_run's specimen sheared without the bond stage."""
    out = tmp_path_factory.mktemp("unbonded")
    config = load_scene(None, **dict(SMALL, stages=["generate", "consolidate", "shear"]))
    summary = Pipeline(config, out, device=module_device, log=None).run()
    return config, out, summary


def shear_records(out):
    """The shear's records as results.h5 holds them: name -> (steps, values)."""
    with h5py.File(out / "results.h5", "r") as f:
        return {name: (g["step"][()], g["value"][()]) for name, g in f["observables"].items()}


def box(sim):
    """(width, height) [m] of the box of four walls {x: n.x = position}, normals +x, -x, +y, -y."""
    w = sim.wall_state().position
    return -(w[0] + w[1]), -(w[2] + w[3])


def test_the_consolidated_specimen_holds_the_confining_stress(small_run):
    """Measured independently of what stopped the stage (summed wall forces, kernel
    forces): the disks' own contact forces give the confining stress and a balanced
    specimen; the layers are as dense as each other."""
    config, out, summary = small_run
    consolidated = mhwarp.Simulation.from_checkpoint(out / "checkpoints" / "consolidate.h5")
    stress = love_stress(consolidated)
    # within the servo's tolerance plus the share of the wall force carried by unbalanced
    # forces (the ratio below): 3 %
    assert np.diag(stress) == pytest.approx([config.confining_stress] * 2, rel=0.03)
    # rotational equilibrium: the average stress is symmetric
    assert abs(stress[0, 1] - stress[1, 0]) < 0.01 * config.confining_stress
    assert resultant_ratio(consolidated) < 2 * config.unbalanced_force_tolerance
    layers = summary["consolidation"]["layer_void_ratios"]
    assert len(layers) == config.layers
    assert summary["consolidation"]["layer_spread"] == max(layers) - min(layers) < 0.05


def test_the_bonds_are_the_consolidated_contacts(small_run):
    """Without a gap tolerance, bonds form at exactly the pairs that overlap at the end of
    the consolidation (counted here over all pairs), in the box the consolidation left."""
    config, out, summary = small_run
    assert config.bond_gap_tolerance == 0.0
    consolidated = mhwarp.Simulation.from_checkpoint(out / "checkpoints" / "consolidate.h5")
    bonded = mhwarp.Simulation.from_checkpoint(out / "checkpoints" / "bond.h5")
    x, r = consolidated.state().position, consolidated.scene.radius
    i, j = np.triu_indices(len(r), 1)
    overlapping = np.linalg.norm(x[j] - x[i], axis=1) < r[i] + r[j]
    np.testing.assert_array_equal(bonded.bond_state().pairs, np.stack([i[overlapping], j[overlapping]], axis=1))
    assert summary["bonding"]["bond_count"] == np.count_nonzero(overlapping)
    assert summary["bonding"]["area"] == np.prod(box(consolidated))


def test_the_bonding_saturation_is_the_counted_hydrate_area(small_run):
    """Eq. 7 against an area count: the hydrate of each bonded pair counted on a grid, over
    the void area of the box. Eq. 6 takes A_b = Rbar^2 g(beta) for disks in contact: counted
    with each pair at touching distance it holds within 1 % for these radii (up to 1.5
    apart); at the specimen's own centre distances the overlaps of the consolidated
    contacts take 5-8 % of that area (docs/physics.md)."""
    config, out, summary = small_run
    bonding = summary["bonding"]
    bonded = mhwarp.Simulation.from_checkpoint(out / "checkpoints" / "bond.h5")
    pairs = bonded.bond_state().pairs
    x, r = bonded.state().position, bonded.scene.radius
    direction = (x[pairs[:, 1]] - x[pairs[:, 0]]) / np.linalg.norm(x[pairs[:, 1]] - x[pairs[:, 0]], axis=1)[:, None]
    touching = np.concatenate([x[pairs[:, 0]], x[pairs[:, 0]] + direction * (r[pairs[:, 0]] + r[pairs[:, 1]])[:, None]])
    radii = np.concatenate([r[pairs[:, 0]], r[pairs[:, 1]]])
    own = np.stack([np.arange(len(pairs)), len(pairs) + np.arange(len(pairs))], axis=1)
    void = bonding["area"] - np.sum(np.pi * r**2)
    counted = np.sum(bond_area_by_count(touching, radii, own, bonding["beta"], samples=300)) / void
    assert counted == pytest.approx(config.bonding_saturation, rel=0.01)
    overlapped = np.sum(bond_area_by_count(x, r, pairs, bonding["beta"], samples=300)) / void
    assert 0.90 * config.bonding_saturation < overlapped < config.bonding_saturation


def test_one_vtk_frame_per_stage(small_run):
    """One VTK frame at the end of each stage, in stage order (each stage's Simulation
    starts at step 0, so the series counts stages), the bond stage's with the bonded disks."""
    import pyvista as pv

    config, out, _ = small_run
    frames = read_pvd(out / "vtk-stages" / "particles.pvd")
    assert [float(t) for t, _ in frames] == [float(k) for k in range(len(config.stages))]
    bonded = mhwarp.Simulation.from_checkpoint(out / "checkpoints" / "bond.h5")
    bond_frame = pv.read(out / "vtk-stages" / frames[config.stages.index("bond")][1])
    np.testing.assert_allclose(bond_frame.points[:, :2], bonded.state().position, rtol=0, atol=1e-12)


def test_the_ramp_strains_as_the_smoothstep_sum(small_run):
    """The walls start from rest along the smoothstep s(p) = 3p^2 - 2p^3 over the ramp: step
    k moves both walls by the speed 0.5 rate h0 times s(k dt / ramp_time) dt, so the strain
    after n steps is rate dt sum_k s(k dt / ramp_time) (the float32 speed rounds each term
    by 1e-7 at most)."""
    config, out, summary = small_run
    steps, strain = shear_records(out)["axial_strain"]
    n = steps[0] - summary["shear_start_step"]
    dt = float(np.float32(summary["shear"]["dt"]))
    p = np.minimum(np.arange(1, n + 1) * dt * config.strain_rate / config.shear_ramp_strain, 1.0)
    assert 0 < p[-1] < 1
    assert strain[0] == pytest.approx(config.strain_rate * dt * np.sum(3 * p**2 - 2 * p**3), rel=1e-6)


def test_the_shear_is_quasi_static(small_run):
    """The inertial number of the specimen's own disks, I = rate d sqrt(rho / sigma3); the
    unbalanced force ratio of the records once the walls are at speed, below the tolerance;
    the wall speed 0.5 rate h0 of the box the bonding left, against the wave speed."""
    config, out, summary = small_run
    shear = summary["shear"]
    bonded = mhwarp.Simulation.from_checkpoint(out / "checkpoints" / "bond.h5")
    d = float(np.mean(2 * bonded.scene.radius))
    assert shear["inertial_number"] == pytest.approx(
        config.strain_rate * d * math.sqrt(config.grain_density / config.confining_stress), rel=1e-12)
    assert shear["inertial_number"] < config.max_inertial_number
    records = shear_records(out)
    strain = records["axial_strain"][1]
    ratio = records["unbalanced_force_ratio"][1][strain >= 0.5 * config.shear_ramp_strain]
    assert len(ratio) > 3
    assert shear["unbalanced_force_ratio_mean"] == pytest.approx(np.mean(ratio), rel=1e-12)
    assert shear["unbalanced_force_ratio_max"] == np.max(ratio) > shear["unbalanced_force_ratio_mean"]
    assert shear["unbalanced_force_ratio_mean"] < config.unbalanced_force_tolerance
    assert not [warning for warning in summary["warnings"] if "quasi-static" in warning]
    assert shear["height0"] == box(bonded)[1]
    assert shear["wall_speed"] == 0.5 * config.strain_rate * shear["height0"]
    assert shear["wall_speed_over_wave_speed"] == shear["wall_speed"] / shear["wave_speed"]


def test_the_shear_steps_are_estimated_before_it_runs(small_run):
    """The shear runs to the final strain plus half a ramp (the ramp applies half its
    strain) at its own dt, its last record at its last step; the pre-run estimate (lightest
    disk, beta = 1) is within 5 %: beta and the bond stiffness E beta^2 / g(beta) differ a
    little from the estimate's."""
    from mhwarp.biaxial.pipeline import estimate_shear

    config, out, summary = small_run
    shear = summary["shear"]
    assert shear["steps"] == round((config.final_axial_strain + 0.5 * config.shear_ramp_strain)
                                   / (config.strain_rate * shear["dt"]))
    steps, _ = shear_records(out)["q"]
    assert steps[-1] == summary["shear_start_step"] + shear["steps"] and np.all(np.diff(steps) > 0)
    assert estimate_shear(config, "cpu")[0] == pytest.approx(shear["steps"], rel=0.05)


def test_the_results_are_those_of_the_records(small_run):
    """q = sigma1 - sigma3 and p = (sigma1 + sigma3) / 2 at every record; the peak and the
    rest of the results are read off the records on disk; the lateral walls held sigma3."""
    config, out, summary = small_run
    records = shear_records(out)
    sigma1, sigma3, q = (records[name][1] for name in ("sigma1", "sigma3", "q"))
    np.testing.assert_array_equal(q, sigma1 - sigma3)
    np.testing.assert_array_equal(records["p"][1], 0.5 * (sigma1 + sigma3))
    results = summary["results"]
    peak = int(np.argmax(q))
    assert results["peak_q"] == q[peak] == results["sigma1_at_peak"] - results["sigma3_at_peak"]
    assert results["axial_strain_at_peak"] == records["axial_strain"][1][peak]
    assert results["final_axial_strain"] == records["axial_strain"][1][-1]
    assert results["final_axial_strain"] == pytest.approx(config.final_axial_strain, rel=0.05)
    np.testing.assert_equal(results, summarize_run({name: list(v) for name, (_, v) in records.items()}))
    np.testing.assert_allclose(sigma3, config.confining_stress, rtol=0.05)


def test_bonds_raise_the_peak(small_run, unbonded_run):
    """The same specimen (seed, generation, consolidation) sheared with and without its
    hydrate bonds: the bonds carry deviator stress on top of the sand's."""
    assert small_run[2]["results"]["peak_q"] > 1.5 * unbonded_run[2]["results"]["peak_q"]


def test_a_run_folder_holds_its_outputs(small_run):
    config, out, summary = small_run
    for name in ("results.h5", "summary.json", "stress_strain.png", "broken_bonds.png", "vtk/particles.pvd",
                 "checkpoints/generate.h5", "checkpoints/consolidate.h5", "checkpoints/bond.h5",
                 "checkpoints/shear.h5"):
        assert (out / name).exists(), name
    with h5py.File(out / "results.h5", "r") as f:
        assert f.attrs["status"] == "complete"
        assert f["observables/q/value"].attrs["unit"] == "Pa"
        for name in ("axial_strain", "volumetric_strain", "sigma1", "sigma3", "p", "intact_bonds",
                     "broken_shear", "coordination_contacts", "coordination_bonds", "kinetic_energy",
                     "unbalanced_force_ratio", "width", "height"):
            assert name in f["observables"], name


def test_records_are_on_disk_while_shearing(tmp_path, device):
    """A run stopped inside the shear stage leaves results.h5 with the records so far."""
    import mhwarp.biaxial as biaxial

    config = load_scene(None, **SMALL)
    pipeline = Pipeline(config, tmp_path, device=device, log=None)
    original = biaxial.Pipeline.write_results

    def stop_after_first_running_write(self, status="complete"):
        original(self, status)
        if status == "running":
            raise KeyboardInterrupt  # the user stops the run inside the shear stage
    biaxial.Pipeline.write_results = stop_after_first_running_write
    try:
        with pytest.raises(KeyboardInterrupt):
            pipeline.run()
    finally:
        biaxial.Pipeline.write_results = original
    with h5py.File(tmp_path / "results.h5", "r") as f:
        assert f.attrs["status"] == "running"
        strain = f["observables/axial_strain/value"][()]
    assert 0 < strain[-1] < config.final_axial_strain
    # resuming inside the shear stage finishes the run as if it had never stopped
    finished = resume(tmp_path / "checkpoints" / "shear.h5", log=None)
    uninterrupted = Pipeline(config, tmp_path / "straight", device=device, log=None).run()
    np.testing.assert_equal(finished["results"], uninterrupted["results"])
    with h5py.File(tmp_path / "results.h5", "r") as f:
        assert f.attrs["status"] == "complete"


def test_resume_from_bond_checkpoint_matches(small_run, tmp_path):
    """Resumed from the bonding checkpoint, the shear writes the records of the run again, to
    the bit, and the same results; the results are the records' (a NaN would fail)."""
    config, out, summary = small_run
    before = shear_records(out)
    again = resume(out / "checkpoints" / "bond.h5", log=None)
    after = shear_records(out)
    assert sorted(after) == sorted(before)
    for name in before:
        np.testing.assert_array_equal(after[name][0], before[name][0])
        np.testing.assert_array_equal(after[name][1], before[name][1])
    np.testing.assert_equal(again["results"], summary["results"])  # bitwise the same numbers
    assert again["results"]["peak_q"] == np.max(after["q"][1])


def copied_with_config(run, copy, name, **changes):
    """A copy of the run folder ``run`` at ``copy`` whose checkpoint ``name`` holds its run
    config with ``changes``; returns that checkpoint's path."""
    import shutil

    from mhwarp.simulation import Simulation

    shutil.copytree(run, copy)
    path = copy / "checkpoints" / name
    sim = Simulation.from_checkpoint(path)
    extra = dict(sim.checkpoint_extra)
    extra["config"] = dict(extra["config"], **changes)
    sim.save_checkpoint(path, extra=extra)
    return path


def test_resume_accepts_a_checkpoint_from_before_the_friction_descent(small_run, tmp_path):
    """A checkpoint whose config still holds the consolidation's old lock margin (removed
    with the friction descent; read by no later stage) resumes to the same results."""
    config, out, summary = small_run
    path = copied_with_config(out, tmp_path / "old", "bond.h5", consolidation_lock_margin=0.003)
    again = resume(path, log=None)
    np.testing.assert_equal(again["results"], summary["results"])


def test_resume_refuses_a_folder_of_another_run(small_run, tmp_path):
    """A checkpoint resumed in a folder whose other checkpoints are another run's (another
    seed) is refused: the outputs would mix."""
    from mhwarp.io.checkpoint import CheckpointError

    config, out, summary = small_run
    copied_with_config(out, tmp_path / "mixed", "generate.h5", seed=config.seed + 1)
    with pytest.raises(CheckpointError, match="checkpoints of another run.*generate.h5"):
        resume(tmp_path / "mixed" / "checkpoints" / "bond.h5", log=None)


def test_scene_file_errors_name_the_field():
    with pytest.raises(SceneError, match="consolidation_lock_margin.*was removed.*delete the line"):
        config_from_toml("[consolidation]\nconsolidation_lock_margin = 0.003\n")
    with pytest.raises(SceneError, match=r"specimen.consolidation_friction.*move it to \[consolidation\]"):
        config_from_toml("[specimen]\nconsolidation_friction = 0.2\n")
    with pytest.raises(SceneError, match="specimen.radius.*not a known key"):
        config_from_toml("[specimen]\nradius = 0.003\n")
    with pytest.raises(SceneError, match="specimen.particle_count"):
        config_from_toml("[specimen]\nparticle_count = -3\n")
    with pytest.raises(SceneError, match="shear.strain_rate.*not a number"):
        config_from_toml('[shear]\nstrain_rate = "fast"\n')
    with pytest.raises(SceneError, match="S_H >= 1"):
        config_from_toml("[bonds]\nbonding_saturation = 0.8\n")
    # disks do not jam at a void ratio of 0.9 (the bonding saturation's reach is not asked)
    with pytest.raises(SceneError, match="looser than any jammed disk packing"):
        config_from_toml("[specimen]\ntarget_void_ratio = 0.9\ngeneration_void_ratio = 0.9\n"
                         "[bonds]\nbonding_saturation = 0.95\npore_filling_saturation = 0.0\n")
    with pytest.raises(SceneError, match="hexagonal"):
        config_from_toml("[specimen]\ntarget_void_ratio = 0.05\n")
    with pytest.raises(SceneError, match="not valid TOML"):
        config_from_toml("[specimen\n")
    with pytest.raises(SceneError, match="diameter_min"):
        config_from_toml("[specimen]\ndiameter_min = -0.006\n")
    with pytest.raises(SceneError, match=r"specimen.generation_friction.*outside \[0, 10\]"):
        config_from_toml("[specimen]\ngeneration_friction = -0.2\n")
    with pytest.raises(SceneError, match="shear.record_every_strain.*not below final_axial_strain"):
        config_from_toml("[shear]\nfinal_axial_strain = 0.004\nrecord_every_strain = 0.004\n")
    with pytest.raises(SceneError, match="shear.shear_ramp_strain.*not below final_axial_strain"):
        config_from_toml("[shear]\nfinal_axial_strain = 0.002\n")
    # a short shear (--final-strain 0.004) keeps the default frame and checkpoint intervals: none
    # but the stage's own at its end
    assert config_from_toml("[shear]\nfinal_axial_strain = 0.004\n").checkpoint_every_strain == 0.01
    config = config_from_toml(DEFAULT_SCENE)
    assert config.particle_count == 6000 and config.bonding_saturation == 0.24


def test_mohr_coulomb_recovers_known_parameters():
    c, phi = 0.4e6, 25.0
    sigma3 = np.array([0.5e6, 1e6, 2e6])
    # sigma1 = sigma3 tan^2(45 + phi/2) + 2 c tan(45 + phi/2)
    k = np.tan(np.radians(45 + phi / 2))
    sigma1 = sigma3 * k**2 + 2 * c * k
    c_fit, phi_fit = mohr_coulomb(sigma3, sigma1)
    assert c_fit == pytest.approx(c, rel=1e-9) and phi_fit == pytest.approx(phi, rel=1e-9)


def test_summary_of_a_known_curve():
    eps = np.linspace(0, 0.15, 301)
    q = 1e6 * np.where(eps < 0.03, eps / 0.03 * 3, 3 - (eps - 0.03) / 0.12)
    ev = 0.01 * eps - 0.2 * np.maximum(eps - 0.02, 0)  # contraction then dilation at slope 0.19
    records = {"axial_strain": list(eps), "q": list(q), "volumetric_strain": list(ev),
               "sigma1": list(q + 1e6), "sigma3": [1e6] * len(eps)}
    r = summarize_run(records)
    assert r["peak_q"] == pytest.approx(3e6) and r["axial_strain_at_peak"] == pytest.approx(0.03)
    assert r["max_dilatancy"] == pytest.approx(0.19, rel=1e-6)
    assert r["residual_q"] == pytest.approx(1e6 * (3 - (0.1425 - 0.03) / 0.12), rel=1e-3)
    assert not r["peak_is_last_record"]
    rising = {k: v[:10] for k, v in records.items()}  # cut before the peak: q still rising at the end
    assert summarize_run(rising)["peak_is_last_record"]


@pytest.mark.slow
def test_default_specimen_meets_the_void_ratio(tmp_path):
    """The embedded default scene (6,000 disks) to 2 % axial strain on the CPU: void ratio
    within the tolerance of 0.21 after consolidation, layers reported, a peak q."""
    config = load_scene(None, final_axial_strain=0.02, output_vtk=False)
    summary = Pipeline(config, tmp_path, device="cpu", log=None).run()
    cons = summary["consolidation"]
    assert abs(cons["void_ratio"] - 0.21) <= 0.01
    assert len(cons["layer_void_ratios"]) == config.layers and cons["layer_spread"] < 0.03
    assert summary["bonding"]["bond_count"] > 10000
    assert summary["results"]["peak_q"] > 2e6


@pytest.fixture(scope="module")
def generated_1000(tmp_path_factory, module_device):
    from mhwarp.biaxial.stages import STAGES

    config = load_scene(None, particle_count=1000, layers=2)
    pipeline = Pipeline(config, tmp_path_factory.mktemp("gen1000"), device=module_device, log=None)
    return config, STAGES[0].run(pipeline, None)


def consolidated(generated, out, **changes):
    """Consolidate the generated specimen with config ``changes``; returns (config, pipeline)."""
    import dataclasses

    from mhwarp.biaxial.stages import STAGES

    config, sim = generated
    config = dataclasses.replace(config, **changes)
    pipeline = Pipeline(config, out, device=str(sim.device), log=None)
    pipeline.consolidated = STAGES[1].run(pipeline, sim)
    return config, pipeline


def stop_at_first_checkpoint(pipeline, run):
    """Call ``run()`` and stop it just after the pipeline's next checkpoint is written (as
    a killed run would stop)."""

    class Stop(Exception):
        pass

    saved = pipeline.checkpoint

    def stop(*args, **kwargs):
        saved(*args, **kwargs)
        raise Stop

    pipeline.checkpoint = stop
    with pytest.raises(Stop):
        run()
    pipeline.checkpoint = saved


@pytest.mark.parametrize("target", [0.215, 0.21])
def test_consolidation_hits_the_void_ratio_in_closed_loop(generated_1000, tmp_path, target):
    """The friction is lowered from the shearing friction, the specimen balanced at each
    level, until the balanced specimen is within a quarter of the tolerance of the target
    (with a fixed friction the two targets would give one void ratio)."""
    config, pipeline = consolidated(generated_1000, tmp_path, target_void_ratio=target)
    cons = pipeline.summary["consolidation"]
    sim = pipeline.consolidated
    # the void ratio counted on a 0.25 mm grid (a thirtieth of the smallest diameter: the
    # count's own error is below 1e-3 in void ratio) and the balance and stress from the
    # disks' contact forces, not from the quantities the stage stopped on
    assert void_ratio_by_count(sim, 0.25e-3) == pytest.approx(target, abs=0.25 * config.void_ratio_tolerance + 1e-3)
    assert resultant_ratio(sim) < 2 * config.unbalanced_force_tolerance
    assert np.diag(love_stress(sim)) == pytest.approx([config.confining_stress] * 2, rel=0.03)
    levels = cons["levels"]
    assert config.consolidation_friction is None and levels[0]["friction"] == config.friction
    # within a start, each level lower in friction and no looser than the one before (to
    # 1e-4: at high friction a packing at balance hardly moves), carried on
    first = [lv for lv in levels if lv["attempt"] == 1]
    assert all(b["friction"] < a["friction"] and b["void_ratio"] < a["void_ratio"] + 1e-4
               for a, b in zip(first, first[1:]))
    assert first[-1]["void_ratio"] < first[0]["void_ratio"] - 0.005
    assert cons["starts"][0] == config.friction
    assert not pipeline.summary["warnings"]


def test_consolidation_resumes_inside_the_descent(generated_1000, tmp_path):
    """A run stopped after the first balanced level of the friction descent continues from
    that level's checkpoint to the same specimen, bit for bit, as a run not stopped."""
    import dataclasses

    from mhwarp.biaxial.stages import STAGES
    from mhwarp.simulation import Simulation

    config, sim = generated_1000
    config = dataclasses.replace(config, stages=["generate", "consolidate"])
    whole = Pipeline(config, tmp_path / "whole", device=str(sim.device), log=None)
    whole_sim = STAGES[1].run(whole, sim)

    stopped = Pipeline(config, tmp_path / "stopped", device=str(sim.device), log=None)
    stopped.checkpoint(sim, "generate", finished=True)
    stop_at_first_checkpoint(stopped, lambda: STAGES[1].run(stopped, sim))
    path = tmp_path / "stopped" / "checkpoints" / "consolidate.h5"
    levels = Simulation.from_checkpoint(path).checkpoint_extra["progress"]["levels"]
    assert len(levels) == 1 and levels[0]["friction"] == config.friction
    summary = resume(path, device=str(sim.device), log=None)
    again = Simulation.from_checkpoint(tmp_path / "stopped" / "checkpoints" / "consolidate.h5")
    assert summary["consolidation"]["levels"] == whole.summary["consolidation"]["levels"]
    assert summary["consolidation"]["steps"] == whole.summary["consolidation"]["steps"]
    np.testing.assert_array_equal(again.state().position, whole_sim.state().position)


def test_generation_resumes_after_a_layer(generated_1000, tmp_path):
    """A generation stopped after its first layer's checkpoint is resumed by `resume` to the
    same specimen, bit for bit, as the generation not stopped."""
    import dataclasses

    from mhwarp.biaxial.stages import STAGES
    from mhwarp.simulation import Simulation

    config, whole = generated_1000
    config = dataclasses.replace(config, stages=["generate"])

    stopped = Pipeline(config, tmp_path / "stopped", device=str(whole.device), log=None)
    stop_at_first_checkpoint(stopped, lambda: STAGES[0].run(stopped, None))
    path = tmp_path / "stopped" / "checkpoints" / "generate.h5"
    first = Simulation.from_checkpoint(path)
    assert first.checkpoint_extra["progress"]["layers_done"] == 1
    assert first.scene.radius.size == config.particle_count // 2
    resume(path, device=str(whole.device), log=None)
    again = Simulation.from_checkpoint(path)
    assert again.checkpoint_extra["finished"]
    np.testing.assert_array_equal(again.state().position, whole.state().position)


def test_consolidation_resumes_a_checkpoint_of_the_first_descent(generated_1000, tmp_path):
    """A level checkpoint written by the first form of the descent (no start_steps, no
    bracket of frictions) resumes, and ends on the run not stopped."""
    import dataclasses

    from mhwarp.biaxial.stages import STAGES
    from mhwarp.simulation import Simulation

    config, sim = generated_1000
    config = dataclasses.replace(config, stages=["generate", "consolidate"])
    whole = Pipeline(config, tmp_path / "whole", device=str(sim.device), log=None)
    STAGES[1].run(whole, sim)

    stopped = Pipeline(config, tmp_path / "stopped", device=str(sim.device), log=None)
    stopped.checkpoint(sim, "generate", finished=True)
    stop_at_first_checkpoint(stopped, lambda: STAGES[1].run(stopped, sim))
    path = tmp_path / "stopped" / "checkpoints" / "consolidate.h5"
    level = Simulation.from_checkpoint(path)
    extra = dict(level.checkpoint_extra)
    extra["progress"] = {k: v for k, v in extra["progress"].items()
                         if k not in ("start_steps", "too_dense", "too_loose")}
    level.save_checkpoint(path, extra=extra)
    summary = resume(path, device=str(sim.device), log=None)
    assert summary["consolidation"]["void_ratio"] == whole.summary["consolidation"]["void_ratio"]


def test_consolidation_warns_when_the_target_is_out_of_reach(generated_1000, tmp_path):
    config, pipeline = consolidated(generated_1000, tmp_path, target_void_ratio=0.30)
    warnings = " ".join(pipeline.summary["warnings"])
    assert "already denser than the target 0.3" in warnings and "off the target 0.3" in warnings
    # no start again can make a specimen looser than it was generated
    assert pipeline.summary["consolidation"]["starts"] == [config.friction]


def test_consolidation_ends_when_the_band_is_finer_than_the_specimen_resolves(generated_1000, tmp_path):
    """A void-ratio tolerance of 1e-6 cannot be met by any friction (the balanced void
    ratio also depends on the path): the descent stops once the frictions known too loose
    and too dense are within 2 %, keeps its level and warns, instead of running out of
    steps."""
    config, pipeline = consolidated(generated_1000, tmp_path, target_void_ratio=0.215, void_ratio_tolerance=1e-6)
    cons = pipeline.summary["consolidation"]
    assert cons["balanced"] and cons["steps"] < 0.5 * config.consolidation_max_steps
    assert len(cons["levels"]) < 40 and len(cons["starts"]) <= config.consolidation_attempts
    assert any("off the target 0.215" in w for w in pipeline.summary["warnings"])


def test_consolidation_starts_again_when_a_friction_is_too_low(generated_1000, tmp_path):
    """Frictionless from the start the specimen balances denser than the band: the stage
    starts again from the generated specimen with more friction, until in the band."""
    config, pipeline = consolidated(generated_1000, tmp_path, target_void_ratio=0.215, consolidation_friction=0.0)
    cons = pipeline.summary["consolidation"]
    assert cons["levels"][0]["friction"] == 0.0 and cons["levels"][0]["void_ratio"] < 0.215 - 0.0025
    assert len(cons["starts"]) > 1 and cons["starts"][1] > cons["starts"][0]
    assert void_ratio_by_count(pipeline.consolidated, 0.25e-3) == pytest.approx(
        0.215, abs=0.25 * config.void_ratio_tolerance + 1e-3)
    assert not pipeline.summary["warnings"]


def test_tall_layers_are_compacted_to_their_targets(tmp_path, device):
    """Layers over 1 m of loose height (as in a million-disk specimen) get more pushing
    stress and less damping, and still reach their height targets; a specimen over 2 m tall
    is consolidated with less damping, and comes to balance. A narrow 1,200-disk specimen
    2.3 m tall, whose two loose layers are 2 m high, is generated as dense as the default one
    (frictionless: three disks wide, a column with friction jams in arches before its target)."""
    from mhwarp.biaxial.stages import STAGES

    config = load_scene(None, particle_count=1200, aspect_ratio=80.0, layers=2, generation_friction=0.0)
    pipeline = Pipeline(config, tmp_path, device=device, log=None)
    sim = STAGES[0].run(pipeline, None)
    report = pipeline.summary["generation"]
    for layer in report["layers"]:
        assert layer["loose_height"] > 1.0 and layer["local_damping"] == 0.3
        assert layer["stress"] > config.generation_stress * 3
        assert layer["stop"] == "height" and layer["steps"] < config.generation_max_steps
        # the speed limit is the dynamic one here (the strain-rate limit would be ~15 m/s)
        dynamic = math.sqrt(0.05 * layer["stress"] / config.grain_density)
        assert layer["wall_speed_limit"] == pytest.approx(dynamic)
        assert dynamic < config.generation_strain_rate * layer["loose_height"]
    assert abs(report["void_ratio"] - 0.236) < 0.01 and report["height"] > 2.0
    STAGES[1].run(pipeline, sim)
    cons = pipeline.summary["consolidation"]
    # (three disks wide, the specimen is mostly wall zone: its void ratio is not the point)
    assert cons["local_damping"] == 0.3 and cons["balanced"]
    assert cons["unbalanced_force_ratio"] < config.unbalanced_force_tolerance


def test_a_layer_still_compacting_is_not_taken_for_done(tmp_path, device):
    """Without the size rules a tall layer is pushed at the full generation stress while its
    wall still moves: it must not count as "as compact as it gets" (the rule that only looked
    at the stress stopped the first layer after 112,600 steps at void ratio 0.75)."""
    from mhwarp.biaxial.stages import STAGES

    config = load_scene(None, particle_count=1200, aspect_ratio=80.0, layers=2, generation_stress_height=100.0,
                        generation_local_damping=0.7, generation_max_steps=120_000, generation_friction=0.0)
    pipeline = Pipeline(config, tmp_path, device=device, log=None)
    STAGES[0].run(pipeline, None)
    first = pipeline.summary["generation"]["layers"][0]
    assert first["stop"] == "max_steps" and first["stress"] == config.generation_stress


def test_friction_in_generation_keeps_the_layers_from_densifying(generated_1000, tmp_path):
    """A wall pushing frictionless disks leaves a compaction front near random close packing
    that the shearing friction cannot loosen afterwards; layers compacted with the default
    generation friction stay looser once consolidated with the shearing friction throughout."""
    from mhwarp.biaxial.stages import STAGES, box_dimensions
    from mhwarp.scene import LinearContact
    from mhwarp.simulation import Simulation
    from mhwarp.biaxial.specimen import void_ratio

    config, generated = generated_1000
    assert config.generation_friction == 0.2
    frictionless = load_scene(None, particle_count=1000, layers=2, generation_friction=0.0)
    pipeline = Pipeline(frictionless, tmp_path, device=str(generated.device), log=None)
    results = []
    for sim in (generated, STAGES[0].run(pipeline, None)):
        scene = sim.scene_now()
        scene.contact = LinearContact(config.normal_stiffness, config.shear_stiffness, config.friction)
        scene.local_damping = config.local_damping
        nxt = Simulation(scene, device=sim.device)
        nxt.set_dt(config.consolidation_dt_fraction * nxt.critical_dt)
        for wall in range(4):
            nxt.set_wall_servo(wall, config.confining_stress)
        nxt.run(6000)
        results.append(void_ratio(nxt.scene.radius, np.prod(box_dimensions(nxt))))
    with_friction, without = results
    assert with_friction > without + 0.01, results


def test_a_scene_chooses_its_stages(small_run, unbonded_run, tmp_path, device):
    """run.stages: without 'bond' the shear runs on the unbonded specimen, the consolidated
    one of the run with bonds to the bit; a list the stages cannot run is refused before any
    work."""
    _, out, summary = unbonded_run
    assert "bonding" not in summary
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["consolidate.h5", "generate.h5", "shear.h5"]
    alone, bonded = (mhwarp.Simulation.from_checkpoint(run / "checkpoints" / "consolidate.h5")
                     for run in (out, small_run[1]))
    np.testing.assert_array_equal(alone.state().position, bonded.state().position)
    sheared = mhwarp.Simulation.from_checkpoint(out / "checkpoints" / "shear.h5")
    assert sheared.model.bond_count == 0
    for stages, words in ((["consolidate"], "needs generate"), (["generate", "consolidate", "shear", "shear"], "twice"),
                          (["generate", "melt"], "not a stage"), ([], "is empty"),
                          (["generate", "consolidate", "shear", "bond"], "comes after 'shear'")):
        with pytest.raises(SceneError, match=f"run.stages.*{words}"):
            load_scene(None, stages=stages)
    # a run of the first two stages stops there, with its checkpoints
    short = load_scene(None, **dict(SMALL, stages=["generate", "consolidate"]))
    assert "consolidation" in Pipeline(short, tmp_path / "two", device=device, log=None).run()


def test_bond_gap_tolerance_bonds_near_pairs(small_run, tmp_path):
    """bonds.bond_gap_tolerance is read: pairs up to that gap apart are bonded too, each
    within the tolerance of touching."""
    import dataclasses

    config, out, summary = small_run
    sim = mhwarp.Simulation.from_checkpoint(out / "checkpoints" / "consolidate.h5")
    gap = 0.3e-3
    wide = dataclasses.replace(config, bond_gap_tolerance=gap)
    pipeline = Pipeline(wide, tmp_path, device=str(sim.device), log=None)
    from mhwarp.biaxial.stages import STAGE_TYPES
    bonded = STAGE_TYPES["bond"].run(pipeline, sim)
    report = pipeline.summary["bonding"]
    touching = summary["bonding"]["bond_count"]
    assert report["bond_count"] == touching + report["bonds_across_gaps"] and report["bonds_across_gaps"] > 0
    pairs = bonded.bond_state().pairs
    x, r = bonded.state().position, bonded.scene.radius
    gaps = np.linalg.norm(x[pairs[:, 1]] - x[pairs[:, 0]], axis=1) - r[pairs[:, 0]] - r[pairs[:, 1]]
    assert np.all(gaps <= gap) and np.count_nonzero(gaps > 0) == report["bonds_across_gaps"]
    assert report["beta"] < summary["bonding"]["beta"]  # the same hydrate over more bonds


def test_the_bond_stage_makes_bonds_of_the_scene_thickness_factor(small_run, tmp_path):
    """bonds.bond_thickness_factor reaches the bonds the stage makes (the same pairs, the
    stiffnesses over the factor) and the results' parameters."""
    import dataclasses

    from mhwarp.arguments import scene_parameters
    from mhwarp.biaxial.stages import STAGE_TYPES

    config, out, summary = small_run
    sim = mhwarp.Simulation.from_checkpoint(out / "checkpoints" / "consolidate.h5")
    made = {}
    for factor in (1.0, 4.0):
        pipeline = Pipeline(dataclasses.replace(config, bond_thickness_factor=factor), tmp_path / f"f{factor:g}",
                            device=str(sim.device), log=None)
        made[factor] = STAGE_TYPES["bond"].run(pipeline, sim)
    one, four = (made[f].model.bond_properties for f in (1.0, 4.0))
    np.testing.assert_array_equal(made[4.0].bond_state().pairs, made[1.0].bond_state().pairs)
    np.testing.assert_allclose(four.normal_stiffness, one.normal_stiffness / 4.0, rtol=1e-14)
    np.testing.assert_array_equal(four.compressive_strength, one.compressive_strength)
    assert scene_parameters(made[4.0].scene)["bond_thickness_factor"] == 4.0


def test_scene_file_reference_is_made_from_the_settings():
    """docs/scene-file.md carries the tables the settings table makes (regenerate with
    `python -m mhwarp.biaxial.schema --markdown`), and the default scene reads back as the
    defaults."""
    from pathlib import Path

    from mhwarp.biaxial.config import BiaxialConfig
    from mhwarp.biaxial.schema import reference_markdown

    doc = (Path(__file__).resolve().parent.parent / "docs" / "scene-file.md").read_text()
    assert reference_markdown() in doc
    assert config_from_toml(DEFAULT_SCENE) == BiaxialConfig()


def test_rolling_resistance_runs_through_every_stage(tmp_path, device):
    """contact.rolling_coefficient > 0: the generation, consolidation and shear all carry the
    rolling law (one history layout from stage to stage), and its checkpoint resumes."""
    config = load_scene(None, **dict(SMALL, rolling_coefficient=0.2, bonding_saturation=0.0))
    summary = Pipeline(config, tmp_path, device=device, log=None).run()
    sim = mhwarp.Simulation.from_checkpoint(tmp_path / "checkpoints" / "shear.h5")
    assert sim.contact.rolling.coefficient == 0.2 and sim.model.history_slots == 2
    contacts = sim.contact_state()
    assert np.count_nonzero(contacts.rolling_moment) > 0.5 * len(contacts.pairs)
    # the rolling moment is capped at mu_r Rbar F_n, Rbar = R_a R_b / (R_a + R_b), and the
    # shear drives some contacts to the cap (the observer's F_n is k_n times the overlap
    # after the step; the kernel's, before it: 1e-3)
    r = sim.scene.radius
    ra, rb = r[contacts.pairs[:, 0]], r[contacts.pairs[:, 1]]
    limit = sim.contact.rolling.coefficient * ra * rb / (ra + rb) * contacts.normal_force
    assert np.all(np.abs(contacts.rolling_moment) <= limit * (1 + 1e-3))
    assert np.count_nonzero(np.abs(contacts.rolling_moment) >= limit * (1 - 1e-3)) > 0
    # the pre-run estimate counts the rolling spring in the step (rel 5 %: the lightest disk
    # of the specimen against the smallest diameter of the grading)
    from mhwarp.biaxial.pipeline import estimate_shear
    assert estimate_shear(config, "cpu")[0] == pytest.approx(summary["shear"]["steps"], rel=0.05)
    # resumed after the consolidation, the shear gives the same numbers bit for bit
    again = resume(tmp_path / "checkpoints" / "consolidate.h5", log=None)
    np.testing.assert_equal(again["results"], summary["results"])
