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

SMALL = dict(particle_count=150, layers=2, final_axial_strain=0.004, record_every_strain=0.0005,
             checkpoint_every_strain=0.002, frame_every_strain=0.002)


@pytest.fixture(scope="module")
def small_run(tmp_path_factory, module_device):
    out = tmp_path_factory.mktemp("biaxial")
    config = load_scene(None, **SMALL)
    summary = Pipeline(config, out, device=module_device, log=None).run()
    return config, out, summary


def test_pipeline_runs_all_stages(small_run):
    config, out, summary = small_run
    cons = summary["consolidation"]
    # measured independently of what stopped the stage (summed wall forces, kernel forces):
    # the disks' own contact forces give the confining stress and a balanced specimen
    consolidated = mhwarp.Simulation.from_checkpoint(out / "checkpoints" / "consolidate.h5")
    stress = love_stress(consolidated)
    # within the servo's tolerance plus the share of the wall force carried by unbalanced
    # forces (the ratio below): 3 %
    assert np.diag(stress) == pytest.approx([config.confining_stress] * 2, rel=0.03)
    # rotational equilibrium: the average stress is symmetric
    assert abs(stress[0, 1] - stress[1, 0]) < 0.01 * config.confining_stress
    assert resultant_ratio(consolidated) < 2 * config.unbalanced_force_tolerance
    # layers as dense as each other: the under-compaction evens out the consolidation
    assert len(cons["layer_void_ratios"]) == 2 and cons["layer_spread"] < 0.05
    bonding = summary["bonding"]
    assert bonding["bond_count"] > 100 and 0 < bonding["beta"] < 2
    # Eq. 7 against an area count: the hydrate of each bonded pair counted on a grid, over the
    # void area of the box. Eq. 6 takes A_b = Rbar^2 g(beta) for disks in contact: counted with
    # each pair at touching distance it holds within 1 % for these radii (up to 1.5 apart);
    # at the specimen's own centre distances the overlaps of the consolidated contacts take
    # 5-8 % of that area (docs/physics.md)
    bonded = mhwarp.Simulation.from_checkpoint(out / "checkpoints" / "bond.h5")
    # one VTK frame at the end of each stage, the bond stage's with the bonded disks
    from mhwarp.io.vtp import read_pvd
    frames = read_pvd(out / "vtk-stages" / "particles.pvd")
    assert len(frames) == len(config.stages)
    # in stage order: each stage's Simulation starts at step 0, the series counts stages
    assert [float(t) for t, _ in frames] == [float(k) for k in range(len(config.stages))]
    import pyvista as pv
    bond_frame = pv.read(out / "vtk-stages" / frames[2][1])
    np.testing.assert_allclose(bond_frame.points[:, :2], bonded.state().position, rtol=0, atol=1e-12)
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
    shear = summary["shear"]
    assert shear["inertial_number"] < 1e-3
    # the pre-run estimate (lightest disk, beta = 1) against the steps run: beta and the
    # bond stiffness E beta^2 / g(beta) differ a little from the estimate's
    from mhwarp.biaxial.pipeline import estimate_shear
    assert estimate_shear(config, "cpu")[0] == pytest.approx(shear["steps"], rel=0.05)
    for key in ("unbalanced_force_ratio_mean", "unbalanced_force_ratio_max", "wall_speed_over_wave_speed"):
        assert math.isfinite(shear[key]) and shear[key] > 0, key
    with h5py.File(out / "results.h5", "r") as f:
        steps = f["observables/axial_strain/step"][()]
        strain = f["observables/axial_strain/value"][()]
    # the walls start from rest along the smoothstep s(p) = 3p^2 - 2p^3 over the ramp: step k
    # moves both walls by the speed 0.5 rate h0 times s(k dt / ramp_time) dt, so the strain
    # after n steps is rate dt sum_k s(k dt / ramp_time) (the float32 speed rounds each term
    # by 1e-7 at most)
    n = steps[0] - summary["shear_start_step"]
    dt = float(np.float32(shear["dt"]))
    p = np.minimum(np.arange(1, n + 1) * dt * config.strain_rate / config.shear_ramp_strain, 1.0)
    assert 0 < p[-1] < 1
    assert strain[0] == pytest.approx(config.strain_rate * dt * np.sum(3 * p**2 - 2 * p**3), rel=1e-6)
    r = summary["results"]
    assert r["final_axial_strain"] == pytest.approx(config.final_axial_strain, rel=0.05)
    assert r["peak_q"] > 0.5e6  # bonded sand at 1 MPa confinement carries a deviator stress
    for name in ("results.h5", "summary.json", "stress_strain.png", "broken_bonds.png", "vtk/particles.pvd",
                 "checkpoints/generate.h5", "checkpoints/consolidate.h5", "checkpoints/bond.h5",
                 "checkpoints/shear.h5"):
        assert (out / name).exists(), name
    with h5py.File(out / "results.h5", "r") as f:
        assert f.attrs["status"] == "complete"
        q = f["observables/q"]
        assert q["value"].attrs["unit"] == "Pa" and len(q["step"]) >= 8
        for name in ("axial_strain", "volumetric_strain", "sigma1", "sigma3", "p", "intact_bonds",
                     "broken_shear", "coordination_contacts", "coordination_bonds", "kinetic_energy",
                     "unbalanced_force_ratio", "width", "height"):
            assert name in f["observables"], name
        sigma3 = f["observables/sigma3/value"][()]
    # lateral walls are servo-held at the confining stress
    np.testing.assert_allclose(sigma3, config.confining_stress, rtol=0.05)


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
    config, out, summary = small_run
    again = resume(out / "checkpoints" / "bond.h5", log=None)
    np.testing.assert_equal(again["results"], summary["results"])  # bitwise the same numbers
    assert np.isfinite(summary["results"]["max_dilatancy"])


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


def test_a_scene_chooses_its_stages(tmp_path, device):
    """run.stages: without 'bond' the shear runs on the unbonded specimen; a list the stages
    cannot run is refused before any work."""
    config = load_scene(None, **dict(SMALL, stages=["generate", "consolidate", "shear"]))
    summary = Pipeline(config, tmp_path, device=device, log=None).run()
    assert "bonding" not in summary and summary["results"]["peak_q"] > 0
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == ["consolidate.h5", "generate.h5",
                                                                           "shear.h5"]
    assert (tmp_path / "results.h5").exists()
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
    assert np.count_nonzero(sim.contact_state().rolling_moment) > 0.5 * len(sim.contact_state().pairs)
    assert summary["results"]["peak_q"] > 0
    # the pre-run estimate counts the rolling spring in the step (rel 5 %: the lightest disk
    # of the specimen against the smallest diameter of the grading)
    from mhwarp.biaxial.pipeline import estimate_shear
    assert estimate_shear(config, "cpu")[0] == pytest.approx(summary["shear"]["steps"], rel=0.05)
    # resumed after the consolidation, the shear gives the same numbers bit for bit
    again = resume(tmp_path / "checkpoints" / "consolidate.h5", log=None)
    np.testing.assert_equal(again["results"], summary["results"])
