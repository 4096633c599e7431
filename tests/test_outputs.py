"""VTK and HDF5 outputs, checkpoints and exact restart."""

import json
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import warp as wp

import mhwarp
from mhwarp.io.writers import standard_writers
from mhwarp.io.checkpoint import CheckpointError

R = 0.00375


def bonded_box_scene(seed=1, speed=1.0):
    rng = np.random.default_rng(seed)
    gx, gy = np.meshgrid(np.arange(6), np.arange(6))
    position = np.stack([gx.ravel() * 2 * R, gy.ravel() * 2 * R], axis=1)
    scene = mhwarp.Scene(position=position, radius=np.full(36, R),
                         velocity=rng.normal(0.0, speed, size=(36, 2)),
                         angular_velocity=rng.normal(0.0, 10.0, size=36))
    scene.bonds = mhwarp.Bonds.at_contacts(scene, beta=0.5)
    scene.walls = mhwarp.Walls.box(-0.01, 0.05, -0.01, 0.05, friction=0.2)
    return scene


def test_vtk_and_hdf5_round_trip(device, tmp_path):
    import pyvista as pv  # a declared dependency: missing, the test fails
    scene = bonded_box_scene()
    sim = mhwarp.Simulation(scene, dt=1.0e-7, device=device, output_dir=tmp_path, writers=standard_writers(100),
                            seed=5)
    sim.run(steps=1000)
    sim.close()
    for name in ("particles.pvd", "bonds.pvd", "breaks.vtp", "run.h5"):
        assert (tmp_path / name).exists(), name
    assert not list(tmp_path.rglob(".*partial*")), "no temporary file may remain"
    series = pv.read(tmp_path / "particles.pvd")
    assert len(list((tmp_path / "particles").glob("*.vtp"))) == 11
    state, bonds = sim.state(), sim.bond_state()
    last = pv.read(sorted((tmp_path / "particles").glob("*.vtp"))[-1])
    assert last.n_points == 36
    np.testing.assert_allclose(last.points[:, :2], state.position, rtol=1e-6)
    np.testing.assert_allclose(last.point_data["radius"], scene.radius)
    np.testing.assert_allclose(last.point_data["angular_velocity"], state.angular_velocity, rtol=1e-6)
    intact_per_disk = np.bincount(bonds.pairs[bonds.intact].ravel(), minlength=36)
    np.testing.assert_array_equal(last.point_data["intact_bonds"], intact_per_disk)
    assert series.n_blocks == 1
    last_bonds = pv.read(sorted((tmp_path / "bonds").glob("*.vtp"))[-1])
    assert last_bonds.n_cells == np.count_nonzero(bonds.intact)  # the intact bonds only
    np.testing.assert_array_equal(last_bonds.cell_data["bond"], np.nonzero(bonds.intact)[0])
    np.testing.assert_allclose(last_bonds.cell_data["normal_force"], bonds.normal_force[bonds.intact], rtol=1e-6)
    breaks = pv.read(tmp_path / "breaks.vtp")
    broken = np.count_nonzero(~bonds.intact)
    assert broken > 0 and breaks.n_points == broken
    order = np.argsort(breaks.point_data["bond"])  # the file lists them in the order they broke
    np.testing.assert_allclose(breaks.points[order, :2], bonds.break_position[~bonds.intact], rtol=1e-6)
    with h5py.File(tmp_path / "run.h5", "r") as f:
        assert f.attrs["status"] == "complete"
        assert f["provenance"].attrs["seed"] == "5"
        params = json.loads(f["parameters"].attrs["json"])
        assert params["bond_count"] == len(bonds.pairs) and params["dt"] == 1e-7
        ke = f["observables/kinetic_energy"]
        assert ke["value"].attrs["unit"] == "J/m" and ke["step"][-1] == 1000 and len(ke["time"]) == 11
        assert ke["value"][-1] == pytest.approx(sim.kinetic_energy(), rel=1e-12)
        table = f["breaks"][()]
        assert len(table) == broken and np.all(np.diff(table["step"]) >= 0)
        np.testing.assert_array_equal(np.sort(table["bond"]), np.nonzero(~bonds.intact)[0])
        assert f["observables/intact_bonds/value"][-1] == np.count_nonzero(bonds.intact)


def test_resume_is_bitwise_equal_to_uninterrupted(device, tmp_path):
    scene = bonded_box_scene(speed=0.5)
    straight = mhwarp.Simulation(scene, dt=1.0e-7, device=device)
    straight.run(1700)
    first = mhwarp.Simulation(scene, dt=1.0e-7, device=device, output_dir=tmp_path,
                              writers=standard_writers(100, 600))
    first.run(1300)  # checkpoint at 1200; the last 100 steps are lost with the "crash"
    resumed = mhwarp.Simulation.from_checkpoint(tmp_path / "checkpoint.h5", device=device)
    assert resumed.step_count == 1200
    resumed.run(500)
    a, b = straight.state(), resumed.state()
    for name in ("position", "velocity", "angle", "angular_velocity", "force", "torque"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    for name in ("intact", "normal_force", "shear_force", "moment", "break_step"):
        assert np.array_equal(getattr(straight.bond_state(), name), getattr(resumed.bond_state(), name))
    assert np.array_equal(straight.wall_state().position, resumed.wall_state().position)
    resumed.close()
    with h5py.File(tmp_path / "run.h5", "r") as f:
        steps = f["observables/kinetic_energy/step"][()]
    assert steps[-1] == 1700 and 1300 in steps  # the series went on in the same file


def test_bad_checkpoints_are_refused(tmp_path, device):
    scene = bonded_box_scene()
    sim = mhwarp.Simulation(scene, dt=1.0e-7, device=device)
    sim.run(50)
    good = sim.save_checkpoint(tmp_path / "good.h5")
    data = good.read_bytes()
    (tmp_path / "truncated.h5").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="truncated or corrupt"):
        mhwarp.Simulation.from_checkpoint(tmp_path / "truncated.h5", device=device)
    (tmp_path / "garbage.h5").write_bytes(b"not hdf5 at all" * 100)
    with pytest.raises(CheckpointError, match="not a readable HDF5"):
        mhwarp.Simulation.from_checkpoint(tmp_path / "garbage.h5", device=device)
    other = tmp_path / "other.h5"
    other.write_bytes(data)
    with h5py.File(other, "a") as f:
        f.attrs["format_version"] = 99
    with pytest.raises(CheckpointError, match="format version 99"):
        mhwarp.Simulation.from_checkpoint(other, device=device)
    with pytest.raises(CheckpointError, match="does not exist"):
        mhwarp.Simulation.from_checkpoint(tmp_path / "missing.h5", device=device)


def test_killed_checkpoint_write_keeps_previous(tmp_path, device):
    scene_code = Path(__file__).read_text().split("def bonded_box_scene")[1].split("\n\n\n")[0]
    script = f"""
import os, sys, numpy as np, mhwarp, mhwarp.io.files as files
R = {R}
def bonded_box_scene{scene_code}
sim = mhwarp.Simulation(bonded_box_scene(), dt=1.0e-7, device=sys.argv[2])
sim.run(100)
sim.save_checkpoint(sys.argv[1])
sim.run(100)
files.replace_atomically = lambda tmp, final: os._exit(9)  # killed between write and rename
sim.save_checkpoint(sys.argv[1])
"""
    target = tmp_path / "checkpoint.h5"
    result = subprocess.run([sys.executable, "-c", script, str(target), device], capture_output=True, text=True)
    assert result.returncode == 9, result.stderr
    resumed = mhwarp.Simulation.from_checkpoint(target, device=device)
    assert resumed.step_count == 100  # the previous checkpoint is intact and usable


def test_nothing_non_finite_is_written(device, tmp_path):
    import pyvista as pv  # a declared dependency: missing, the test fails
    scene = bonded_box_scene()
    sim = mhwarp.Simulation(scene, dt=1.0e-7, device=device, output_dir=tmp_path, writers=standard_writers(50))
    sim.run(100)
    velocity = sim.state().velocity
    velocity[3] = np.nan
    sim.set_state(velocity=velocity)
    with pytest.raises(mhwarp.NonFiniteStateError):
        sim.run(100)
    for frame in (tmp_path / "particles").glob("*.vtp"):
        mesh = pv.read(frame)
        assert np.all(np.isfinite(mesh.points)) and np.all(np.isfinite(mesh.point_data["velocity"]))
    with h5py.File(tmp_path / "run.h5", "r") as f:
        assert f.attrs["status"].startswith("failed: non-finite state at step 100")  # set, then caught
        assert np.all(np.isfinite(f["observables/kinetic_energy/value"][()]))
    # made non-finite inside a step (an infinite load from step 101 on): the chunk runs to
    # the next output step, and the run stops there before any writer sees the state
    base = bonded_box_scene()
    scene = mhwarp.Scene(position=base.position, radius=base.radius, velocity=base.velocity,
                         angular_velocity=base.angular_velocity, external_force=np.zeros((base.count, 2)))
    scene.bonds, scene.walls = base.bonds, base.walls
    out = tmp_path / "inside"
    sim = mhwarp.Simulation(scene, dt=1.0e-7, device=device, output_dir=out, writers=standard_writers(50))
    sim.run(100)
    load = np.zeros((scene.count, 2))
    load[3, 1] = np.inf  # written to the device as a blow-up would (set_external_load refuses it)
    sim.control.external_force.assign(wp.array(load, dtype=sim.control.external_force.dtype, device=device))
    with pytest.raises(mhwarp.NonFiniteStateError, match="step 101"):
        sim.run(100)
    assert sim.step_count == 150
    frames = sorted((out / "particles").glob("*.vtp"))
    assert len(frames) == 3  # steps 0, 50, 100
    for frame in frames:
        mesh = pv.read(frame)
        assert np.all(np.isfinite(mesh.points)) and np.all(np.isfinite(mesh.point_data["velocity"]))
    with h5py.File(out / "run.h5", "r") as f:
        assert f.attrs["status"].startswith("failed: non-finite state at step 101")
        assert np.all(np.isfinite(f["observables/kinetic_energy/value"][()]))


def test_vtkhdf_series_reads_back_with_vtk(device, tmp_path):
    import vtk  # comes with pyvista, a declared dependency
    from vtk.util.numpy_support import vtk_to_numpy
    sim = mhwarp.Simulation(bonded_box_scene(), dt=1.0e-7, device=device, output_dir=tmp_path,
                            writers=standard_writers(200, vtk_format="vtkhdf"))
    sim.run(1000)
    state, bonds = sim.state(), sim.bond_state()
    for name in ("particles", "bonds"):
        reader = vtk.vtkHDFReader()
        reader.SetFileName(str(tmp_path / f"{name}.vtkhdf"))
        reader.UpdateInformation()
        times = reader.GetOutputInformation(0).Get(vtk.vtkStreamingDemandDrivenPipeline.TIME_STEPS())
        np.testing.assert_allclose(times, 1.0e-7 * np.arange(0, 1001, 200), rtol=1e-12)
        reader.UpdateTimeStep(times[-1])
        out = reader.GetOutputDataObject(0)
        points = vtk_to_numpy(out.GetPoints().GetData())[:, :2]
        np.testing.assert_allclose(points, state.position, rtol=1e-6)
        if name == "bonds":
            assert out.GetNumberOfCells() == np.count_nonzero(bonds.intact)
            np.testing.assert_array_equal(vtk_to_numpy(out.GetCellData().GetArray("bond")), np.nonzero(bonds.intact)[0])
        else:
            np.testing.assert_allclose(vtk_to_numpy(out.GetPointData().GetArray("radius")), sim.scene.radius)


def test_cli_resume_finishes_the_run(device, tmp_path):
    scene = bonded_box_scene(speed=0.5)
    sim = mhwarp.Simulation(scene, dt=1.0e-7, device=device, output_dir=tmp_path, writers=standard_writers(100, 300))
    sim.run(1000, progress=False)  # "killed" after its checkpoint at step 900
    straight = mhwarp.Simulation(scene, dt=1.0e-7, device=device)
    straight.run(1000)
    from mhwarp.cli import main
    assert main(["resume", str(tmp_path / "checkpoint.h5"), "--device", device]) == 0
    with h5py.File(tmp_path / "run.h5", "r") as f:
        assert f.attrs["status"] == "complete" and f["observables/kinetic_energy/step"][-1] == 1000
    resumed = mhwarp.Simulation.from_checkpoint(tmp_path / "checkpoint.h5", device=device)
    assert resumed.step_count == 900
    resumed.run(100)
    assert np.array_equal(resumed.state().position, straight.state().position)


def test_checkpoint_keeps_stage_settings(device, tmp_path):
    """Damping, dt and wall control changed during a run survive a checkpoint."""
    scene = bonded_box_scene(speed=0.2)
    sim = mhwarp.Simulation(scene, dt=1.0e-7, device=device)
    sim.set_local_damping(0.7)
    sim.set_dt(5.0e-8)
    sim.set_wall_servo(3, 2.0e4)
    sim.run(200)
    path = sim.save_checkpoint(tmp_path / "stage.h5")
    sim.run(300)
    resumed = mhwarp.Simulation.from_checkpoint(path, device=device)
    assert resumed.local_damping == 0.7 and resumed.dt == 5.0e-8 and resumed.features["local_damping"]
    resumed.run(300)
    assert np.array_equal(resumed.state().position, sim.state().position)
    assert np.array_equal(resumed.wall_state().position, sim.wall_state().position)


def test_a_checkpoint_of_the_earlier_layout_loads(device, tmp_path):
    """A checkpoint of format version 4, written before the bonds went into the force gather
    (per-bond property arrays and bond_force stored, no power laws, a ninth status slot),
    resumes to the same bits as one in today's layout (version 5); a checkpoint moves between
    the CPU's half pairs and the GPU's both-sided evaluation (the bond end copies are rebuilt
    from the bond record, the wall forces evaluated again)."""
    from mhwarp.io.checkpoint import _attrs_checksum, _checksum
    scene = bonded_box_scene(speed=0.2)
    scene.walls = mhwarp.Walls.box(-0.9 * R, 10.9 * R, -0.9 * R, 10.9 * R, friction=0.2)  # pressing the disks
    sim = mhwarp.Simulation(scene, dt=1.0e-7, device=device)
    sim.set_wall_servo(3, 2.0e4)
    sim.run(200)
    path = sim.save_checkpoint(tmp_path / "now.h5")
    walls_at_save = sim.wall_state().force
    sim.run(300)
    old = tmp_path / "old.h5"
    old.write_bytes(path.read_bytes())
    with h5py.File(old, "r+") as f:
        del f["model"]["bond_power_laws"]
        for name in ("bond_normal_stiffness", "bond_shear_stiffness"):
            f["model"].create_dataset(name, data=np.ones(sim.model.bond_count))
        f["state"].create_dataset("bond_force", data=np.zeros((sim.model.bond_count, 2)))
        status = np.append(f["state"]["status"][()], 0)
        del f["state"]["status"]
        f["state"].create_dataset("status", data=status)
        for group, name in (("model", "bond_normal_stiffness"), ("model", "bond_shear_stiffness"),
                            ("state", "bond_force"), ("state", "status")):
            f[group][name].attrs["crc32"] = _checksum(f[group][name][()])
        f.attrs["format_version"] = 4
        f.attrs["attrs_crc32"] = _attrs_checksum(f)
    for p in (path, old):
        resumed = mhwarp.Simulation.from_checkpoint(p, device=device)
        resumed.run(300)
        assert np.array_equal(resumed.state().position, sim.state().position), p.name
        assert np.array_equal(resumed.bond_state().intact, sim.bond_state().intact), p.name
    # the GPU's way (on the CPU here) from the CPU's checkpoint: the higher rows' contact
    # histories and the higher ends' bond copies rebuilt, then within rounding of the run
    both = mhwarp.Simulation.from_checkpoint(path, device="cpu", half_pairs=False)
    assert walls_at_save.max() > 0.0
    np.testing.assert_allclose(both.wall_state().force, walls_at_save, rtol=1e-5)
    ends = both.state_data.end_shear.numpy()[np.argsort(both.model.bond_id.numpy(), kind="stable")]
    np.testing.assert_array_equal(ends[0::2], ends[1::2])
    both.run(300)
    scale = np.max(np.abs(sim.state().position))
    np.testing.assert_allclose(both.state().position, sim.state().position, rtol=0, atol=1e-9 * scale)
    assert np.array_equal(both.bond_state().intact, sim.bond_state().intact)


def test_a_stopped_write_leaves_no_temporary_file(tmp_path):
    """An output whose write raises, or is stopped by SIGTERM under the CLI's handler,
    leaves neither its final name nor its hidden temporary file."""
    from mhwarp.io.files import atomic_file
    target = tmp_path / "out.h5"
    with pytest.raises(RuntimeError):
        with atomic_file(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("disk full")
    assert list(tmp_path.iterdir()) == []
    script = f"""
import os, signal, time
from pathlib import Path
from mhwarp.cli import Terminated, sigterm_raises
from mhwarp.io.files import atomic_file
try:
    with sigterm_raises():
        with atomic_file(Path({str(target)!r})) as tmp:
            tmp.write_text("half")
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(30)
except Terminated:
    raise SystemExit(143)
"""
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert result.returncode == 143, result.stderr
    assert list(tmp_path.iterdir()) == []
