"""Post-processing that shows the failure: the VTK series (intact bonds, breaks at their
pair's midpoint, contacts, walls, displacement and rotation, field data), lean files
(float32, zlib, VTKHDF appended in place), results files as H5MD 1.1, `mhwarp view`, and
every output opened by ParaView's own readers where pvpython is installed."""

import io
import json
import re
import shutil
import subprocess
import textwrap

import h5py
import numpy as np
import pytest

import mhwarp
from mhwarp import paraview, plotting, pvpython
from mhwarp.io.vtk import VTKSeries
from mhwarp.io.vtp import read_pvd
from mhwarp.kernels import BREAK_MODE_NAMES
from mhwarp.io.writers import standard_writers

R = 0.00375


def pulled_box_scene(precision="mixed"):
    """36 bonded disks in a wall box, pulled apart and spun: bonds break while they run."""
    rng = np.random.default_rng(3)
    gx, gy = np.meshgrid(np.arange(6), np.arange(6))
    position = np.stack([gx.ravel() * 2 * R, gy.ravel() * 2 * R], axis=1)
    scene = mhwarp.Scene(position=position, radius=np.full(36, R), velocity=rng.normal(0.0, 1.0, size=(36, 2)),
                         angular_velocity=rng.normal(0.0, 10.0, size=36), precision=precision)
    scene.bonds = mhwarp.Bonds.at_contacts(scene, beta=0.5)
    scene.walls = mhwarp.Walls.box(-0.01, 0.05, -0.01, 0.05, friction=0.2)
    return scene


@pytest.fixture(scope="module")
def plain_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("plain")
    sim = mhwarp.Simulation(pulled_box_scene(), dt=1.0e-7, device="cpu", output_dir=out,
                            writers=standard_writers(250), seed=7)
    sim.run(1000)
    sim.close()
    return out, sim


@pytest.fixture(scope="module")
def pipeline_run(tmp_path_factory):
    from mhwarp.biaxial.pipeline import Pipeline
    from mhwarp.biaxial.schema import load_scene

    out = tmp_path_factory.mktemp("pipeline")
    config = load_scene(None, particle_count=60, layers=1, final_axial_strain=0.01, record_every_strain=0.0002,
                        frame_every_strain=0.004, checkpoint_every_strain=0.005, strain_rate=0.5,
                        shear_ramp_strain=0.0002)
    log = io.StringIO()
    summary = Pipeline(config, out, device="cpu", log=log).run()
    (out / "log.txt").write_text(log.getvalue())
    return out, config, summary


def test_frames_show_the_failure(plain_run):
    import pyvista as pv  # a declared dependency: missing, the test fails
    out, sim = plain_run
    entries = {name: read_pvd(out / f"{name}.pvd") for name in ("particles", "bonds", "contacts", "breaks", "walls")}
    assert all(len(e) == 5 for e in entries.values())  # steps 0, 250, ..., 1000
    bonds, state, scene = sim.bond_state(), sim.state(), sim.scene
    assert 0 < np.count_nonzero(~bonds.intact) < len(bonds.pairs)
    for k, (time, relative) in enumerate(entries["particles"]):
        step = 250 * k
        particles = pv.read(out / relative)
        xy = np.asarray(particles.points[:, :2], dtype=np.float64)
        assert particles.field_data["step"][0] == step and particles.field_data["time"][0] == pytest.approx(time)
        # the bonds drawn are the intact ones of that frame; the breaks, those broken by then
        frame_bonds = pv.read(out / entries["bonds"][k][1])
        broken_by_then = np.nonzero(~bonds.intact & (bonds.break_step <= step))[0]
        assert frame_bonds.n_cells == len(bonds.pairs) - len(broken_by_then)
        assert not set(frame_bonds.cell_data["bond"]) & set(broken_by_then)
        breaks = pv.read(out / entries["breaks"][k][1])
        assert breaks.n_cells == breaks.n_lines == len(broken_by_then)  # a line cell per broken bond
        if len(broken_by_then):
            i, j = breaks.cell_data["i"], breaks.cell_data["j"]
            np.testing.assert_array_equal(np.stack([i, j], 1), bonds.pairs[breaks.cell_data["bond"]])
            assert np.all(np.diff(breaks.cell_data["break_step"]) >= 0)  # in the order they broke
            ends = breaks.points[breaks.lines.reshape(-1, 3)[:, 1:], :2]  # between the pair's current centres
            np.testing.assert_allclose(ends[:, 0], xy[i], atol=1e-7)
            np.testing.assert_allclose(ends[:, 1], xy[j], atol=1e-7)
            assert set(breaks.cell_data["break_mode"]) <= {1, 2, 3, 4}
    last = pv.read(out / entries["particles"][-1][1])
    np.testing.assert_allclose(last.point_data["displacement"][:, :2], state.position - scene.position, atol=1e-7)
    np.testing.assert_allclose(last.point_data["rotation"], state.angle - scene.angle, rtol=1e-6, atol=1e-7)
    contacts, live = pv.read(out / entries["contacts"][-1][1]), sim.contact_state()
    assert contacts.n_cells == len(live.pairs) > 0
    np.testing.assert_allclose(contacts.cell_data["normal_force"], live.normal_force, rtol=1e-6)
    walls = pv.read(out / entries["walls"][-1][1])
    assert walls.n_cells == 4
    ends = walls.points[:, :2].reshape(4, 2, 2)
    normal, position = np.asarray(scene.walls.normal), sim.wall_state().position
    for w in range(4):  # each segment lies on its wall's line n.x = position, corner to corner
        np.testing.assert_allclose(ends[w] @ normal[w], position[w], atol=1e-9)
        assert np.linalg.norm(ends[w, 1] - ends[w, 0]) == pytest.approx(0.06, rel=1e-6)
    units = dict(u.split(" [", 1) for u in last.field_data["units"])
    assert units["displacement"] == "m]" and units["rotation"] == "rad]"
    assert list(last.field_data["break_mode_names"]) == list(BREAK_MODE_NAMES)


def test_files_are_lean(plain_run, tmp_path):
    import pyvista as pv  # a declared dependency: missing, the test fails
    out, sim = plain_run
    particles = pv.read(sorted((out / "particles").glob("*.vtp"))[-1])
    bonds = pv.read(sorted((out / "bonds").glob("*.vtp"))[-1])
    assert "tension_positive_normal_force" not in bonds.cell_data
    assert particles.points.dtype == np.float64  # 'mixed': float64 positions, float32 state
    for name in ("radius", "mass", "velocity", "angular_velocity", "force", "torque", "displacement",
                 "non_affine_displacement", "rotation", "stress", "mean_stress", "deviator_stress"):
        assert particles.point_data[name].dtype == np.float32, name
    assert particles.point_data["id"].dtype == np.int32
    assert bonds.cell_data["normal_force"].dtype == np.float32
    head = (sorted((out / "particles").glob("*.vtp"))[-1]).read_bytes()[:400].decode(errors="replace")
    assert 'compressor="vtkZLibDataCompressor"' in head and 'header_type="UInt64"' in head
    # float64 state: float64 arrays; compressed files smaller than the raw ones
    scene = pulled_box_scene("float64")
    sim64 = mhwarp.Simulation(scene, dt=1.0e-7, device="cpu")
    raw, packed = VTKSeries(tmp_path / "raw", precision="float64", compress=False), VTKSeries(tmp_path / "zip",
                                                                                              precision="float64")
    raw.write_sim(sim64)
    packed.write_sim(sim64)
    mesh = pv.read(tmp_path / "zip" / "particles" / "frame_000000000.vtp")
    assert mesh.point_data["velocity"].dtype == np.float64
    np.testing.assert_array_equal(mesh.point_data["velocity"][:, :2], sim64.state().velocity)
    for name in ("particles", "bonds", "contacts"):
        size = lambda folder: (tmp_path / folder / name / "frame_000000000.vtp").stat().st_size  # noqa: E731
        assert size("zip") < size("raw"), name
        raw_mesh = pv.read(tmp_path / "raw" / name / "frame_000000000.vtp")
        zip_mesh = pv.read(tmp_path / "zip" / name / "frame_000000000.vtp")
        for key in raw_mesh.array_names:
            np.testing.assert_array_equal(np.asarray(raw_mesh[key]), np.asarray(zip_mesh[key]), err_msg=key)


def test_vtkhdf_appends_in_place(tmp_path):
    """A frame is appended by growing the datasets of the same file (not by writing a new
    file with every frame), and every frame reads back (VTK's own reader where installed)."""
    import os

    from mhwarp.io.vtkhdf import read_frames

    sim = mhwarp.Simulation(pulled_box_scene(), dt=1.0e-7, device="cpu", output_dir=tmp_path,
                            writers=standard_writers(200, vtk_format="vtkhdf"))
    inode = os.stat(tmp_path / "particles.vtkhdf").st_ino
    sim.run(1000)
    bonds = sim.bond_state()
    assert os.stat(tmp_path / "particles.vtkhdf").st_ino == inode  # the same file, grown
    with h5py.File(tmp_path / "particles.vtkhdf", "r") as f:
        assert f["VTKHDF/Steps"].attrs["NSteps"] == 6 and f["VTKHDF/Points"].maxshape == (None, 3)
        assert f["VTKHDF/Points"].shape == (6 * 36, 3) and f["VTKHDF/Points"].compression == "gzip"
    frames = read_frames(tmp_path / "bonds.vtkhdf")
    assert [fr["field_data"]["step"][0] for fr in frames] == [0, 200, 400, 600, 800, 1000]
    assert len(frames[-1]["cell_data"]["bond"]) == np.count_nonzero(bonds.intact)
    np.testing.assert_array_equal(frames[-1]["cell_data"]["bond"], np.nonzero(bonds.intact)[0])
    breaks = read_frames(tmp_path / "breaks.vtkhdf")
    assert len(breaks[0]["points"]) == 0 and len(breaks[-1]["points"]) == 2 * np.count_nonzero(~bonds.intact)
    assert len(breaks[-1]["cells"]["Lines"][1]) - 1 == np.count_nonzero(~bonds.intact)  # a line per break
    import vtk  # comes with pyvista, a declared dependency
    from vtk.util.numpy_support import vtk_to_numpy
    reader = vtk.vtkHDFReader()
    reader.SetFileName(str(tmp_path / "breaks.vtkhdf"))
    reader.UpdateInformation()
    times = reader.GetOutputInformation(0).Get(vtk.vtkStreamingDemandDrivenPipeline.TIME_STEPS())
    reader.UpdateTimeStep(times[-1])
    out = reader.GetOutputDataObject(0)
    assert out.GetNumberOfCells() == out.GetNumberOfLines() == np.count_nonzero(~bonds.intact)
    assert vtk_to_numpy(out.GetFieldData().GetArray("step"))[0] == 1000
    assert out.GetFieldData().GetAbstractArray("break_mode_names").GetValue(3) == "shear"


def check_h5md(path):
    """The H5MD 1.1 structure, checked by hand against the specification."""
    with h5py.File(path, "r") as f:
        h5md = f["h5md"]
        assert list(h5md.attrs["version"]) == [1, 1] and h5md.attrs["version"].dtype.kind == "i"
        for group, names in (("author", ("name",)), ("creator", ("name", "version"))):
            for name in names:  # fixed-length string attributes of scalar dataspace
                attr = h5md[group].attrs.get_id(name)
                assert attr.get_type().get_class() == h5py.h5t.STRING and not attr.get_type().is_variable_str()
                assert attr.shape == ()
        assert h5md["creator"].attrs["name"] == b"mhwarp"
        assert h5md["creator"].attrs["version"].decode() == mhwarp.__version__
        group = f["particles/all"]
        box = group["box"]
        assert box.attrs["dimension"] == 2 and box.attrs["dimension"].shape == ()
        assert [b.decode() for b in box.attrs["boundary"]] == ["none", "none"]
        assert not box.attrs.get_id("boundary").get_type().is_variable_str()
        position = group["position"]
        n = len(group["radius"])
        steps = position["step"][()]
        assert steps.dtype.kind == "i" and np.all(np.diff(steps) > 0) and position["time"].shape == steps.shape
        assert position["value"].shape == (len(steps), n, 2)
        for name, shape in (("velocity", (n, 2)), ("angle", (n,)), ("angular_velocity", (n,))):
            element = group[name]
            assert element["value"].shape == (len(steps),) + shape
            assert element["step"] == position["step"] and element["time"] == position["time"]  # hard links
        assert box["edges/step"] == position["step"] and box["edges/value"].shape == (len(steps), 2)
        for name, element in f["observables"].items():
            assert element["step"].dtype.kind == "i" and np.all(np.diff(element["step"][()]) >= 0), name
            assert len(element["value"]) == len(element["step"]) == len(element["time"]), name
            assert "unit" in element["value"].attrs, name
        bonds = f["connectivity/bonds"]
        assert bonds.shape[1] == 2 and f[bonds.attrs["particles_group"]] == group
        prov = f["provenance"].attrs
        for key in ("mhwarp", "git_commit", "date", "command_line", "device", "seed", "warp", "numpy"):
            assert key in prov, key
        assert re.fullmatch(r"[0-9a-f]{40}|unknown", prov["git_commit"])
        return {"steps": steps, "breaks": f["breaks"][()], "params": f["parameters"], "edges": box["edges/value"][()],
                "position": position["value"][()], "units": json.loads(f["parameters"].attrs["units"])}


def test_results_are_h5md(plain_run, pipeline_run):
    out, sim = plain_run
    check_h5md(out / "run.h5")
    out, config, summary = pipeline_run
    found = check_h5md(out / "results.h5")
    with h5py.File(out / "results.h5", "r") as f:
        assert f["parameters/confining_stress"][()] == config.confining_stress
        assert f["parameters/confining_stress"].attrs["unit"] == "Pa"
        strain = f["observables/axial_strain/value"][()]
        step = f["observables/axial_strain/step"][()]
    assert found["units"]["diameter_min"] == "m"
    # the disks at the start of the shear and at its end; the box shrinks axially
    assert found["steps"][0] == summary["shear_start_step"] and found["steps"][-1] == step[-1]
    assert found["edges"][-1][1] < found["edges"][0][1]
    table = found["breaks"]
    assert len(table) == summary["results"]["broken_bonds_final"] > 0
    assert set(table.dtype.names) >= {"bond", "i", "j", "step", "time", "x", "y", "mode", "axial_strain"}
    np.testing.assert_allclose(table["axial_strain"], np.interp(table["step"], np.r_[found["steps"][0], step],
                                                                np.r_[0.0, strain]))
    pyh5md = pytest.importorskip("pyh5md")  # an independent reader
    with pyh5md.File(out / "results.h5", "r") as f:
        particles = f.particles_group("all")
        position = pyh5md.element(particles, "position")
        assert position.element_type == "TimeElement" and position.value.shape == found["position"].shape
        q = pyh5md.element(f["observables"], "q")
        assert q.value[()].max() == pytest.approx(summary["results"]["peak_q"], rel=1e-12)
        assert list(q.step[()]) == list(step)


def test_pipeline_frames_at_start_and_end(pipeline_run):
    import pyvista as pv  # a declared dependency: missing, the test fails
    out, config, summary = pipeline_run
    entries = read_pvd(out / "vtk" / "particles.pvd")
    first, last = pv.read(out / "vtk" / entries[0][1]), pv.read(out / "vtk" / entries[-1][1])
    assert first.field_data["axial_strain"][0] == 0.0 and first.field_data["step"][0] == summary["shear_start_step"]
    np.testing.assert_array_equal(first.point_data["displacement"], 0.0)
    assert pv.read(out / "vtk" / read_pvd(out / "vtk" / "breaks.pvd")[0][1]).n_cells == 0
    with h5py.File(out / "results.h5", "r") as f:
        final = {name: f[f"observables/{name}/value"][-1] for name in ("axial_strain", "q", "sigma3")}
        final_step = f["observables/q/step"][-1]
    assert last.field_data["step"][0] == final_step  # a frame at exactly the final strain
    for name, value in final.items():
        assert last.field_data[name][0] == pytest.approx(value, rel=1e-9), name
    assert last.field_data["axial_strain"][0] == pytest.approx(config.final_axial_strain, rel=0.02)
    breaks = pv.read(out / "vtk" / read_pvd(out / "vtk" / "breaks.pvd")[-1][1])
    assert breaks.n_lines == summary["results"]["broken_bonds_final"]
    assert np.all((breaks.cell_data["break_axial_strain"] >= 0) & (breaks.cell_data["break_axial_strain"]
                                                                   <= final["axial_strain"] + 1e-9))


def test_view_without_paraview_or_display(pipeline_run, tmp_path, monkeypatch, capsys):
    import mhwarp.view as view

    out, _, _ = pipeline_run
    png = tmp_path / "failure.png"
    assert view.view(out, screenshot=png, renderer="matplotlib") == 0 and png.stat().st_size > 10000
    assert view.view(out, screenshot=tmp_path / "chains.png", show="force_chains", renderer="matplotlib") == 0
    script = (out / "vtk" / "mhwarp_view.py").read_text()
    assert '"Plain circle"' in script and "IndexedColors" in script and "SetScalarBarVisibility" in script
    for colour in plotting.MODE_COLOURS:
        assert colour in script
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(subprocess, "call", lambda *a, **k: pytest.fail("no GUI without a display"))
    capsys.readouterr()
    assert view.view(out) == 0
    err = capsys.readouterr().err.strip()
    assert "no display here" in err and "--screenshot" in err and len(err.splitlines()) == 1


PVPYTHON = shutil.which("pvpython") or shutil.which("pvbatch")
needs_pvpython = pytest.mark.skipif(PVPYTHON is None, reason="ParaView's pvpython is not installed (CI has none): "
                                    "apt-get install paraview python3-paraview, or ParaView 5.11+ from paraview.org")

READ_ALL = textwrap.dedent("""
    import json, sys
    from paraview.simple import PVDReader, XMLPolyDataReader, GetParaViewVersion
    from paraview import servermanager
    version = GetParaViewVersion()
    result = {"version": [version.major, version.minor]}
    for path in sys.argv[1:]:
        reader = PVDReader(FileName=path) if path.endswith(".pvd") else XMLPolyDataReader(FileName=[path])
        times = reader.TimestepValues
        times = list(times) if hasattr(times, "__len__") else [times]
        frames = []
        for t in times or [0.0]:
            reader.UpdatePipeline(t)
            data = servermanager.Fetch(reader)
            fields = data.GetFieldData()
            frames.append({"points": data.GetNumberOfPoints(), "cells": data.GetNumberOfCells(),
                           "point_arrays": sorted(data.GetPointData().GetArrayName(k)
                                                  for k in range(data.GetPointData().GetNumberOfArrays())),
                           "cell_arrays": sorted(data.GetCellData().GetArrayName(k)
                                                 for k in range(data.GetCellData().GetNumberOfArrays())),
                           "step": fields.GetArray("step").GetValue(0) if fields.GetArray("step") else None,
                           "modes": fields.GetAbstractArray("break_mode_names").GetValue(3)
                           if fields.GetAbstractArray("break_mode_names") else None})
        result[path] = {"times": list(times), "frames": frames}
    print("RESULT " + json.dumps(result))
""")


@needs_pvpython
def test_paraview_reads_every_output(plain_run, pipeline_run, tmp_path):
    paths = []
    for folder in (plain_run[0], pipeline_run[0] / "vtk"):
        paths += sorted(str(p) for p in folder.glob("*.pvd")) + [str(folder / "breaks.vtp")]
    script = tmp_path / "read_all.py"
    script.write_text(READ_ALL)
    result = subprocess.run([PVPYTHON, str(script), *paths], capture_output=True, text=True, timeout=300)
    line = [x for x in result.stdout.splitlines() if x.startswith("RESULT ")]
    assert result.returncode == 0 and line, result.stderr[-2000:]
    found = json.loads(line[0][len("RESULT "):])
    import vtk  # comes with pyvista, a declared dependency

    def written(path):  # what the file holds, read by the VTK of the venv
        reader = vtk.vtkXMLPolyDataReader()
        reader.SetFileName(path)
        reader.Update()
        data = reader.GetOutput()
        names = lambda d: sorted(d.GetArrayName(k) for k in range(d.GetNumberOfArrays()))  # noqa: E731
        return (data.GetNumberOfPoints(), data.GetNumberOfCells(), names(data.GetPointData()),
                names(data.GetCellData()), data.GetFieldData().GetArray("step").GetValue(0))

    for path in paths:
        seen = found[path]
        entries = read_pvd(path) if path.endswith(".pvd") else [(0.0, path.rsplit("/", 1)[1])]
        if path.endswith(".pvd"):
            np.testing.assert_allclose(seen["times"], [t for t, _ in entries], rtol=1e-9)
        folder = path.rsplit("/", 1)[0]
        assert len(seen["frames"]) == len(entries), path
        for frame, (_, relative) in zip(seen["frames"], entries):
            mine = written(f"{folder}/{relative}")
            assert (frame["points"], frame["cells"], frame["point_arrays"], frame["cell_arrays"],
                    frame["step"]) == mine, path
            assert frame["modes"] == "shear", path
    assert any(f["points"] == 0 for f in found[str(pipeline_run[0] / "vtk" / "breaks.pvd")]["frames"])


@needs_pvpython
def test_pvpython_screenshot(pipeline_run, tmp_path):
    import mhwarp.view as view

    png = tmp_path / "pv.png"
    code = view.view(pipeline_run[0], screenshot=png, renderer="paraview")
    if code != 0 and not view.has_display() and shutil.which("Xvfb") is None:
        pytest.skip("this pvpython cannot render without a display (no EGL or OSMesa) and Xvfb is not installed")
    assert code == 0 and png.stat().st_size > 10000
    matplotlib_image = pytest.importorskip("matplotlib.image")
    image = matplotlib_image.imread(png)
    assert image.shape[0] == 1100 and image.shape[1] > 400
    colours = {tuple(int(255 * c + 0.5) for c in px[:3]) for px in image.reshape(-1, image.shape[-1])[::7]}
    shear = tuple(int(plotting.MODE_COLOURS[3][k:k + 2], 16) for k in (1, 3, 5))
    assert any(max(abs(a - b) for a, b in zip(c, shear)) <= 3 for c in colours), "no shear-coloured break drawn"


def test_resumed_shear_keeps_its_reference(tmp_path):
    """A shear resumed from its checkpoint measures displacement and rotation from the
    start of the shear (kept in results.h5), like the run that never stopped. Without the
    bond stage the simulation's own scene is the start of the consolidation, not of the
    shear, so only the kept reference gives the same frames."""
    import pyvista as pv  # a declared dependency: missing, the test fails
    import mhwarp.biaxial as biaxial
    from mhwarp.biaxial.pipeline import Pipeline, resume
    from mhwarp.biaxial.schema import load_scene

    config = load_scene(None, particle_count=40, layers=1, final_axial_strain=0.004, record_every_strain=0.0002,
                        frame_every_strain=0.002, checkpoint_every_strain=0.002, strain_rate=0.5,
                        shear_ramp_strain=0.0002, stages=["generate", "consolidate", "shear"])
    Pipeline(config, tmp_path / "straight", device="cpu", log=None).run()
    original = biaxial.Pipeline.write_results

    def stop_at_first_checkpoint(self, status="complete"):
        original(self, status)
        if status == "running":
            raise KeyboardInterrupt
    biaxial.Pipeline.write_results = stop_at_first_checkpoint
    try:
        with pytest.raises(KeyboardInterrupt):
            Pipeline(config, tmp_path / "stopped", device="cpu", log=None).run()
    finally:
        biaxial.Pipeline.write_results = original
    resume(tmp_path / "stopped" / "checkpoints" / "shear.h5", log=None)
    mine, theirs = (read_pvd(tmp_path / run / "vtk" / "particles.pvd") for run in ("stopped", "straight"))
    assert [f for _, f in mine] == [f for _, f in theirs] and len(mine) == 3
    a, b = (pv.read(tmp_path / run / "vtk" / entries[-1][1]) for run, entries in (("stopped", mine),
                                                                                    ("straight", theirs)))
    assert np.abs(b.point_data["displacement"]).max() > 0
    for key in a.array_names:
        np.testing.assert_array_equal(np.asarray(a[key]), np.asarray(b[key]), err_msg=key)


# -- issue 30: the fields a DEM researcher expects, exact counts, the views ------------------


def love_sum(position, contacts, bonds):
    """sum over the disk-disk interactions of d (x) f [N m/m... per unit thickness: N]: d the
    branch vector from i to j, f the force on j (normal along n, compression positive;
    shear along perp(n)): the static stress of the assembly times its area, by Love's
    formula, computed here from the contact and bond states alone."""
    total = np.zeros((2, 2))
    parts = [(contacts.pairs, contacts.normal_force, contacts.shear_force)]
    keep = bonds.intact
    parts.append((bonds.pairs[keep], bonds.normal_force[keep], bonds.shear_force[keep]))
    for pairs, fn, fs in parts:
        for (i, j), n_force, s_force in zip(pairs, fn, fs):
            d = position[j] - position[i]
            n = d / np.linalg.norm(d)
            f = n_force * n + s_force * np.array([-n[1], n[0]])
            total += np.outer(d, f)
    return total


def test_frames_carry_per_disk_fields(plain_run):
    import pyvista as pv  # a declared dependency: missing, the test fails
    out, sim = plain_run
    last = pv.read(sorted((out / "particles").glob("*.vtp"))[-1])
    d = last.point_data
    state, scene, contacts, bonds = sim.state(), sim.scene, sim.contact_state(), sim.bond_state()
    n = len(scene.radius)
    np.testing.assert_array_equal(d["id"], np.arange(n))
    np.testing.assert_allclose(d["mass"], scene.mass, rtol=1e-6)
    np.testing.assert_allclose(d["force"][:, :2], state.force, rtol=1e-5, atol=1e-6 * np.abs(state.force).max())
    np.testing.assert_allclose(d["torque"], state.torque, rtol=1e-5, atol=1e-6 * np.abs(state.torque).max())
    # contacts and coordination per disk, counted here by brute force over all pairs
    touching = np.zeros(n, int)
    neighbours = [set() for _ in range(n)]
    for i, j in contacts.pairs:
        touching[i] += 1
        touching[j] += 1
        neighbours[i].add(j)
        neighbours[j].add(i)
    for i, j in bonds.pairs[bonds.intact]:
        neighbours[i].add(j)
        neighbours[j].add(i)
    np.testing.assert_array_equal(d["contacts"], touching)
    np.testing.assert_array_equal(d["coordination"], [len(s) for s in neighbours])
    assert d["coordination"].max() > d["contacts"].max() or np.any(d["coordination"] != d["contacts"])
    # the disks' Love stresses add up to the assembly's: sum_p A_p sigma_p = sum_c d_c (x) f_c
    stress = np.asarray(d["stress"], dtype=float).reshape(-1, 3, 3)[:, :2, :2]
    area = np.pi * scene.radius ** 2
    expected = love_sum(state.position, contacts, bonds)
    np.testing.assert_allclose((stress * area[:, None, None]).sum(axis=0), expected, rtol=1e-4,
                               atol=1e-4 * np.abs(expected).max())
    sxx, syy, sxy = stress[:, 0, 0], stress[:, 1, 1], 0.5 * (stress[:, 0, 1] + stress[:, 1, 0])
    np.testing.assert_allclose(d["mean_stress"], 0.5 * (sxx + syy), rtol=1e-5, atol=1e-3 * np.abs(sxx).max())
    np.testing.assert_allclose(d["deviator_stress"], np.sqrt((sxx - syy) ** 2 + 4 * sxy ** 2), rtol=1e-5,
                               atol=1e-3 * np.abs(sxx).max())
    # the contacts: force vector on j, overlap and contact point
    frame = pv.read(sorted((out / "contacts").glob("*.vtp"))[-1])
    i, j = contacts.pairs[:, 0], contacts.pairs[:, 1]
    branch = state.position[j] - state.position[i]
    distance = np.linalg.norm(branch, axis=1)
    normal = branch / distance[:, None]
    force = contacts.normal_force[:, None] * normal + contacts.shear_force[:, None] * np.stack(
        [-normal[:, 1], normal[:, 0]], axis=1)
    np.testing.assert_allclose(frame.cell_data["force"][:, :2], force, rtol=1e-5, atol=1e-5 * np.abs(force).max())
    np.testing.assert_allclose(frame.cell_data["overlap"], scene.radius[i] + scene.radius[j] - distance, rtol=1e-4)
    point = frame.cell_data["contact_point"][:, :2]  # on the centre line, inside both disks
    np.testing.assert_allclose(np.linalg.norm(point - state.position[i], axis=1)
                               + np.linalg.norm(state.position[j] - point, axis=1), distance, rtol=1e-5)
    units = dict(u.split(" [", 1) for u in last.field_data["units"])
    assert units["stress"] == "Pa]" and units["mass"] == "kg/m]" and units["torque"] == "N m/m]"
    assert units["non_affine_displacement"] == "m]"


def test_non_affine_displacement_removes_the_affine_part():
    from mhwarp.io.measures import non_affine_displacement

    rng = np.random.default_rng(11)
    x = rng.uniform(0.0, 0.1, size=(400, 2))
    gradient, shift = np.array([[-0.01, 0.002], [0.004, 0.02]]), np.array([1e-3, -2e-3])
    affine = shift + x @ gradient.T
    np.testing.assert_allclose(non_affine_displacement(x, affine), 0.0, atol=1e-15)
    # a slip of the upper half: what an affine field cannot explain stays, with no affine part of its own
    slip = np.where(x[:, 1:] > 0.05, [2e-3, 0.0], [0.0, 0.0])
    residual = non_affine_displacement(x, affine + slip)
    design = np.column_stack([np.ones(len(x)), x - x.mean(axis=0)])
    np.testing.assert_allclose(design.T @ residual, 0.0, atol=1e-15)
    np.testing.assert_allclose(residual, non_affine_displacement(x, slip), atol=1e-15)
    assert np.abs(residual).max() > 5e-4


def test_results_coordination_counts_each_pair_once(pipeline_run):
    import pyvista as pv  # a declared dependency: missing, the test fails
    out, config, summary = pipeline_run
    with h5py.File(out / "results.h5", "r") as f:
        records = {name: f[f"observables/{name}/value"][()] for name in
                   ("coordination", "coordination_contacts", "coordination_bonds")}
        steps = f["observables/coordination/step"][()]
        assert f["observables/coordination/value"].attrs["unit"] == "1"
    assert np.all(records["coordination"] < 6)
    entries = read_pvd(out / "vtk" / "particles.pvd")
    for index in (0, -1):  # the frame at the end of the shear is at the last record's step
        frame = pv.read(out / "vtk" / entries[index][1])
        if frame.field_data["step"][0] != steps[index]:
            continue
        n = frame.n_points
        assert records["coordination_contacts"][index] == pytest.approx(frame.point_data["contacts"].sum() / n)
        assert records["coordination"][index] == pytest.approx(frame.point_data["coordination"].sum() / n)
        bonds = pv.read(out / "vtk" / read_pvd(out / "vtk" / "bonds.pvd")[index][1])
        assert records["coordination_bonds"][index] == pytest.approx(2 * bonds.n_cells / n)
    assert frame.field_data["step"][0] == steps[-1]


def test_records_are_dense_at_the_start_of_the_shear(pipeline_run):
    from mhwarp.biaxial.stages import DENSE_RECORDS

    out, config, summary = pipeline_run
    with h5py.File(out / "results.h5", "r") as f:
        steps = f["observables/q/step"][()]
    start = summary["shear_start_step"]
    gaps = np.diff(np.r_[start, steps])  # gaps[k]: the steps that end at record k
    regular = gaps[-2]  # the last gap can be shorter: the final strain
    dense = steps - start <= DENSE_RECORDS * regular
    assert np.count_nonzero(dense) >= 10 * DENSE_RECORDS  # ten records in each of the first intervals
    assert np.all(gaps[dense] <= -(-regular // 10))
    assert np.all(gaps[~dense][:-1] == regular)


def test_dilatancy_windows_ignore_the_dense_start():
    from mhwarp.biaxial.analysis import summarize_run

    rng = np.random.default_rng(5)
    eps = np.arange(1, 151) * 0.001
    noise = rng.normal(0.0, 2e-5, len(eps))
    eps_v = 0.002 * np.sin(60 * eps) - 0.3 * eps ** 2 + noise  # dilates fastest at the end

    def records(strain, volumetric):
        return {"axial_strain": list(strain), "volumetric_strain": list(volumetric), "q": list(1e6 * strain),
                "sigma1": list(1e6 * strain), "sigma3": list(0 * strain)}

    regular = summarize_run(records(eps, eps_v))["max_dilatancy"]
    dense = np.arange(1, 100) * 0.0001  # the first 1 % again, ten times as often
    strain = np.r_[dense[dense < eps[9]], eps[9:]]
    volumetric = np.interp(strain, eps, eps_v)
    assert summarize_run(records(strain, volumetric))["max_dilatancy"] == pytest.approx(regular, rel=1e-12)


def test_progress_lines_have_elapsed_time_and_eta(pipeline_run):
    from mhwarp.progress import Progress, duration

    now = [100.0]
    progress = Progress(total=1000, done=200, clock=lambda: now[0])
    assert progress.line(200) == "elapsed 0 s, ETA unknown"
    now[0] = 190.0  # 90 s for 300 steps: 500 steps left take 150 s
    assert progress.line(500) == "elapsed 1 min 30 s, ETA 2 min 30 s"
    assert duration(3 * 3600 + 7 * 60 + 5) == "3 h 07 min"
    lines = [x for x in (pipeline_run[0] / "log.txt").read_text().splitlines() if "[shear] axial strain" in x]
    assert len(lines) >= 2 and all(re.search(r"elapsed \d.*, ETA (\d|unknown)", x) for x in lines)
    assert lines[-1].endswith("ETA 0 s")


def test_no_cuda_driver_line_on_the_cpu():
    import sys

    code = "from mhwarp.cli import _quiet_warp; _quiet_warp('cpu'); import warp; warp.init(); print('ok')"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0 and result.stdout.strip() == "ok", result.stderr
    assert "CUDA driver" not in result.stderr


def test_csv_of_the_records(pipeline_run, tmp_path):
    import csv

    from mhwarp.cli import main

    out, config, summary = pipeline_run
    with open(out / "results.csv") as f:
        rows = list(csv.reader(f))
    header = rows[0]
    assert header[:5] == ["step", "time [s]", "axial_strain [1]", "lateral_strain [1]", "volumetric_strain [1]"]
    assert "q [Pa]" in header and "coordination [1]" in header
    table = np.array(rows[1:], dtype=float)
    with h5py.File(out / "results.h5", "r") as f:
        np.testing.assert_array_equal(table[:, 0], f["observables/q/step"][()])
        np.testing.assert_array_equal(table[:, header.index("q [Pa]")], f["observables/q/value"][()])
        np.testing.assert_array_equal(table[:, 1], f["observables/q/time"][()])
    # `mhwarp export` writes the same from results.h5, and the series with strain as their time
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    (copy / "results.csv").unlink()
    assert main(["export", str(copy), "--time", "strain"]) == 0
    assert (copy / "results.csv").read_text() == (out / "results.csv").read_text()
    import pyvista as pv
    for name in ("particles", "bonds", "breaks", "walls", "contacts"):
        by_strain, by_time = read_pvd(copy / "vtk" / f"{name}_strain.pvd"), read_pvd(copy / "vtk" / f"{name}.pvd")
        assert [f for _, f in by_strain] == [f for _, f in by_time]
        for strain, relative in by_strain:
            assert strain == pytest.approx(pv.read(copy / "vtk" / relative).field_data["axial_strain"][0], rel=1e-9)
    assert by_strain[-1][0] == pytest.approx(config.final_axial_strain, rel=0.02)


def test_stage_series_have_every_stage(pipeline_run):
    import pyvista as pv
    out = pipeline_run[0] / "vtk-stages"
    times = {name: [t for t, _ in read_pvd(out / f"{name}.pvd")] for name in ("particles", "bonds", "breaks")}
    assert times["bonds"] == times["breaks"] == times["particles"] == [0.0, 1.0, 2.0, 3.0]
    bonds = [pv.read(out / f) for _, f in read_pvd(out / "bonds.pvd")]
    assert [b.n_lines for b in bonds][:2] == [0, 0] and all(b.n_lines > 0 for b in bonds[2:])  # bonded from 2
    assert [b.n_points for b in bonds][:2] == [0, 0]


def test_view_refuses_a_frame_out_of_range_in_one_line(pipeline_run, tmp_path, capsys):
    from mhwarp.cli import main

    out = pipeline_run[0]
    count = len(read_pvd(out / "vtk" / "particles.pvd"))
    for frame in (99, -999, count):
        with pytest.raises(SystemExit) as caught:
            main(["view", str(out), "--screenshot", str(tmp_path / "x.png"), "--frame", str(frame)])
        message = str(caught.value)
        assert f"--frame {frame}" in message and f"-{count} to {count - 1}" in message and "\n" not in message
    with pytest.raises(SystemExit) as caught:
        main(["view", str(out), "--screenshot", str(tmp_path / "missing" / "x.png")])
    assert "--screenshot" in str(caught.value) and "does not exist" in str(caught.value)
    assert "\n" not in str(caught.value) and not (tmp_path / "missing").exists()


def test_vtkhdf_on_paraview_511_is_named(tmp_path, monkeypatch, capsys):
    import mhwarp.view as view

    fake = tmp_path / "pvpython"
    fake.write_text("#!/bin/sh\nif [ \"$1\" = --version ]; then echo 'paraview version 5.11.0'; exit 0; fi\n"
                    "printf '\\033[0m\\033[31m(   1.0s) [paraview ] vtkHDFReader.cxx:300 ERR| vtkHDFReader: "
                    "Unknown data set type: PolyData\\033[0m\\n' >&2; exit 1\n")
    fake.chmod(0o755)
    sim = mhwarp.Simulation(pulled_box_scene(), dt=1.0e-7, device="cpu", output_dir=tmp_path / "run",
                            writers=standard_writers(100, vtk_format="vtkhdf"))
    sim.run(100)
    why = pvpython.vtkhdf_unreadable(tmp_path / "run", str(fake))
    assert "5.12" in why and "5.11" in why and "\n" not in why
    monkeypatch.setattr(view, "find_pvpython", lambda: str(fake))
    capsys.readouterr()
    assert view.view(tmp_path / "run", screenshot=tmp_path / "x.png", renderer="paraview") == 1
    err = capsys.readouterr().err
    assert "5.12" in err and "\x1b" not in err and len(err.strip().splitlines()) == 1
    # a ParaView error line is passed on without its colour escapes and log prefix
    ok, message = pvpython.run_pvpython(str(fake), tmp_path / "s.py", tmp_path / "y.png", -1, "failure")
    assert not ok and message.startswith("vtkHDFReader: Unknown data set type") and "\x1b" not in message


def test_one_palette_for_plots_and_views(pipeline_run, tmp_path, monkeypatch):
    import matplotlib.figure

    from mhwarp.biaxial.analysis import plot_run

    seen = {}

    def record(fig, path, **kwargs):
        seen[str(path)] = [line.get_color() for ax in fig.axes for line in ax.lines]

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", record)
    records = {"axial_strain": [0.0, 0.01], "q": [0.0, 1.0], "volumetric_strain": [0.0, 0.0],
               **{f"broken_{m}": [0, 1] for m in ("tension", "compression", "shear", "rolling")}}
    plot_run(records, tmp_path)
    assert seen[str(tmp_path / "broken_bonds.png")] == plotting.MODE_COLOURS[1:]
    script = paraview.write_script(pipeline_run[0] / "vtk").read_text()
    assert "MODE_COLOURS = " + repr(plotting.MODE_COLOURS) in script


@needs_pvpython
def test_pvpython_views_of_every_kind(pipeline_run, tmp_path):
    import mhwarp.view as view

    matplotlib_image = pytest.importorskip("matplotlib.image")
    for show in ("failure", "rotation", "force_chains", "displacement"):
        png = tmp_path / f"{show}.png"
        code = view.view(pipeline_run[0], screenshot=png, renderer="paraview", show=show)
        if code != 0 and not view.has_display() and shutil.which("Xvfb") is None:
            pytest.skip("this pvpython cannot render without a display and Xvfb is not installed")
        assert code == 0 and png.stat().st_size > 10000, show
        image = matplotlib_image.imread(png)
        colours = {tuple(int(255 * c + 0.5) for c in px[:3]) for px in image.reshape(-1, image.shape[-1])[::5]}

        def near(colour):
            target = tuple(int(colour[k:k + 2], 16) for k in (1, 3, 5))
            return any(max(abs(a - b) for a, b in zip(c, target)) <= 12 for c in colours)

        if show == "failure":  # the band: the top of the non-affine displacement's map, or beyond it
            assert near(plotting.SEQUENTIAL[1]) or near(plotting.BEYOND[1]), "no disk slipped"
        if show == "rotation":  # signed rotation: both ends of the diverging map, or beyond them
            assert near(plotting.DIVERGING[0]) or near(plotting.BEYOND[0]), "no disk rotated one way"
            assert near(plotting.DIVERGING[2]) or near(plotting.BEYOND[1]), "no disk rotated the other way"
        if show == "force_chains":
            assert near(plotting.COMPRESSION[1]) or near(plotting.BEYOND[1]), "no strong contact drawn"
