"""Bad input is refused in one line before any work, and never mixes or loses results."""

import numpy as np
import pytest

from mhwarp.cli import main


def run(argv, capsys):
    code = main(argv)
    captured = capsys.readouterr()
    return code, captured.err


def test_a_reused_output_folder_is_refused_and_overwrite_replaces_it(tmp_path, capsys, device):
    out = tmp_path / "run"
    small = ["--particles", "40", "--final-strain", "0.0005", "--device", device, "--output", str(out)]
    scene = tmp_path / "small.toml"
    scene.write_text("[specimen]\nlayers = 1\n[shear]\nrecord_every_strain = 0.0002\nframe_every_strain = 0.0002\n"
                     "checkpoint_every_strain = 0.0004\nstrain_rate = 0.5\nshear_ramp_strain = 0.0002\n")
    assert main(["run", str(scene), *small]) == 0
    frames = (out / "vtk" / "particles.pvd").read_text().count("<DataSet")
    code, err = run(["run", str(scene), *small], capsys)
    assert code == 2 and "holds the outputs of another run" in err and "--overwrite" in err
    assert "Traceback" not in err
    # refused before anything was written: the first run's series is as it was
    assert (out / "vtk" / "particles.pvd").read_text().count("<DataSet") == frames
    assert main(["run", str(scene), *small, "--overwrite"]) == 0
    assert (out / "vtk" / "particles.pvd").read_text().count("<DataSet") == frames  # replaced, not appended


@pytest.mark.parametrize("output", ["", "."])
def test_an_output_that_is_not_a_folder_of_its_own_is_refused(output, capsys):
    code, err = run(["run", "--output", output], capsys)
    assert code == 2 and "--output" in err and "not a folder of its own" in err


def test_an_output_naming_a_file_is_refused(tmp_path, capsys):
    target = tmp_path / "file.txt"
    target.write_text("x")
    code, err = run(["run", "--output", str(target)], capsys)
    assert code == 2 and "is a file" in err


def test_empty_folder_and_binary_scene_files_are_refused(tmp_path, capsys):
    empty = tmp_path / "empty.toml"
    empty.write_text("  \n")
    code, err = run(["check", str(empty)], capsys)
    assert code == 2 and "is empty" in err
    code, err = run(["check", str(tmp_path)], capsys)
    assert code == 2 and "is a folder" in err
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"\xff\xfe\x00\x81 scene")
    code, err = run(["check", str(binary)], capsys)
    assert code == 2 and "UTF-8" in err and "Traceback" not in err


def test_a_negative_pore_filling_saturation_is_named_as_such(tmp_path, capsys):
    scene = tmp_path / "shp.toml"
    scene.write_text("[bonds]\npore_filling_saturation = -0.5\n")
    code, err = run(["check", str(scene)], capsys)
    assert code == 2 and "bonds.pore_filling_saturation" in err and "outside [0, 1)" in err
    assert "S_H >= 1" not in err


def test_campaign_names_that_collide_are_refused(tmp_path, capsys):
    code, err = run(["campaign", "--saturations", "0.24", "0.244", "--pressures", "1e6", "--output",
                     str(tmp_path / "c")], capsys)
    assert code == 2 and "both name run S24_p1MPa" in err
    assert not (tmp_path / "c" / "S24_p1MPa").exists()


SMALL_SCENE = ("[specimen]\nlayers = 1\n[shear]\nrecord_every_strain = 0.0002\nframe_every_strain = 0.0002\n"
               "checkpoint_every_strain = 0.0004\nstrain_rate = 0.5\nshear_ramp_strain = 0.0002\n")


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory, module_device):
    folder = tmp_path_factory.mktemp("finished")
    scene = folder / "small.toml"
    scene.write_text(SMALL_SCENE)
    out = folder / "run"
    assert main(["run", str(scene), "--particles", "40", "--final-strain", "0.0008", "--device", module_device,
                 "--output", str(out)]) == 0
    return out, module_device


def test_resume_writes_next_to_the_checkpoint_it_was_given(finished_run, tmp_path, capsys):
    import shutil
    out, device = finished_run
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    original = (out / "vtk" / "particles.pvd").read_text()
    for name in ("results.h5", "summary.json"):
        (copy / name).unlink()
    assert main(["resume", str(copy / "checkpoints" / "bond.h5"), "--device", device]) == 0
    assert (out / "vtk" / "particles.pvd").read_text() == original  # the original run is untouched
    assert (copy / "results.h5").exists() and (copy / "summary.json").exists()


def tamper(path, group, name, change, restamp):
    import h5py

    from mhwarp.io.checkpoint import _attrs_checksum, _checksum
    with h5py.File(path, "r+") as f:
        data = f[group][name][()]
        data = change(data)
        f[group][name][...] = data
        if restamp:  # a crafted file: its checksums made to match (the dataset's, the layout's)
            f[group][name].attrs["crc32"] = _checksum(f[group][name][()])
            f.attrs["attrs_crc32"] = _attrs_checksum(f)


@pytest.mark.parametrize("group, name, change, restamp, message", [
    ("state", "neighbor_index", lambda d: d ^ 0x5A5A, False, "fail their checksum"),
    ("state", "bond_intact", lambda d: 1 - d, False, "fail their checksum"),
    ("state", "neighbor_count", lambda d: d + 10**6, True, "neighbor_count outside"),
    ("state", "neighbor_index", lambda d: d + 10**6, True, "neighbor_index names a disk outside"),
    ("model", "bond_a", lambda d: d + 10**6, True, "bond_a, bond_b are not pairs"),
    ("state", "bond_intact", lambda d: d + 7, True, "bond_intact holds values"),
    ("model", "radius", lambda d: -d, True, "/model/radius is not what its scene gives"),
    # a listed pair naming another pair's bond (the force kernel looks the bond's ends up by it)
    ("state", "neighbor_bond", lambda d: np.where(d >= 0, (d + 1) % (d.max() + 1), d), True,
     "neighbor_bond names a bond of another pair"),
])
def test_corrupt_or_crafted_checkpoints_are_refused_in_one_line(finished_run, tmp_path, capsys, group, name, change,
                                                                 restamp, message):
    import shutil
    out, device = finished_run
    path = tmp_path / "bond.h5"
    shutil.copy(out / "checkpoints" / "bond.h5", path)
    tamper(path, group, name, change, restamp)
    code, err = run(["resume", str(path), "--device", device], capsys)
    assert code == 2 and message in err and "Traceback" not in err


@pytest.mark.parametrize("key, value, restamp, message", [
    ("dt", 1.0, False, "fail their checksum"), ("dt", 1.0, True, "critical step"),
    ("step_count", -100, True, "step_count = -100 is not a count of steps"),
    ("half_pairs", True, True, "half_pairs = True (None or false)")])
def test_a_checkpoint_with_crafted_settings_is_refused(finished_run, tmp_path, capsys, key, value, restamp,
                                                       message):
    """An edited settings attribute fails the attribute checksum; a crafted one with its
    checksum remade is still re-validated (dt against the critical step, the step count,
    the pair evaluation: only the CPU's both-sided choice is kept in a checkpoint)."""
    import json
    import shutil

    import h5py

    from mhwarp.io.checkpoint import _attrs_checksum
    out, device = finished_run
    path = tmp_path / "bond.h5"
    shutil.copy(out / "checkpoints" / "bond.h5", path)
    with h5py.File(path, "r+") as f:
        settings = json.loads(f.attrs["settings"])
        settings[key] = value
        f.attrs["settings"] = json.dumps(settings)
        if restamp:
            f.attrs["attrs_crc32"] = _attrs_checksum(f)
    code, err = run(["resume", str(path), "--device", device], capsys)
    assert code == 2 and message in err


def test_a_specimen_too_large_for_the_machine_is_refused_before_any_work(tmp_path, capsys):
    code, err = run(["run", "--particles", "1000000000", "--output", str(tmp_path / "big")], capsys)
    assert code == 2 and "int32" in err
    code, err = run(["run", "--particles", "100000000", "--output", str(tmp_path / "big")], capsys)
    assert code == 2 and "GB" in err
    assert not (tmp_path / "big").exists()


def test_ctrl_c_leaves_a_resumable_run_and_says_how(tmp_path, capsys, monkeypatch, device):
    import mhwarp.biaxial as biaxial
    scene = tmp_path / "small.toml"
    scene.write_text(SMALL_SCENE)
    out = tmp_path / "run"

    def interrupted(self, pipeline, sim, resume=None):
        raise KeyboardInterrupt

    with monkeypatch.context() as patch:
        patch.setattr(biaxial.Bond, "run", interrupted)
        code, err = run(["run", str(scene), "--particles", "40", "--final-strain", "0.0008", "--device", device,
                         "--output", str(out)], capsys)
    assert code == 130 and "interrupted" in err and "Traceback" not in err
    hint = err.split("Resume with: mhwarp resume ")[1].strip()
    assert hint.endswith("consolidate.h5")
    assert main(["resume", hint, "--device", device]) == 0
    assert (out / "summary.json").exists()


@pytest.mark.parametrize("text, field, words", [
    ("[run]\nseed = -1\n", "run.seed", "integer >= 0"),
    ('[bonds]\nrolling_length = "banana"\n', "bonds.rolling_length", "not one of"),
    ("[specimen]\ngradation = [[0.006, 0.0], [0.009]]\n", "specimen.gradation", "ragged"),
    ("[specimen]\ntarget_void_ratio = 1.5\n", "specimen.target_void_ratio", "looser than any jammed"),
    ("[specimen]\naspect_ratio = 0.01\n", "specimen.layers", "grains thick"),
    ("[shear]\nstrain_rate = 100.0\n", "shear.strain_rate", "inertial number"),
    ("[shear]\nshear_dt_fraction = -0.1\n", "shear.shear_dt_fraction", "(0, 1]"),
    ("[bonds]\ntemperature = 500.0\n", "bonds.temperature", "no hydrate bond exists"),
    ("[bonds]\npore_pressure = -1.0e6\n", "bonds.pore_pressure", "not a positive number"),
    ("[bonds]\nhydrate_density = 0.0\n", "bonds.hydrate_density", "not a positive number"),
    ("a = " + "[" * 5000 + "]" * 5000 + "\n", "deep.toml", "too deeply"),
    ('[bonds]\nrolling_length = "' + "x" * 3_000_000 + '"\n', "bonds.rolling_length", "characters)"),
    ("[bonds]\nbond_gap_tolerance = 0.01\n", "bonds.bond_gap_tolerance", "half the smallest diameter"),
    ("[specimen]\nparticle_count = 9223372036854775807\n", "specimen.particle_count", "int32"),
    ('[run]\nstages = ["generate", "shear", "consolidate"]\n', "run.stages", "needs consolidate"),
    ("[contact]\nrolling_coefficient = -0.1\n", "contact.rolling_coefficient", "outside"),
])
def test_check_refuses_bad_settings_in_one_line(tmp_path, capsys, text, field, words):
    scene = tmp_path / "deep.toml"
    scene.write_text(text)
    code, err = run(["check", str(scene)], capsys)
    assert code == 2 and field in err and words in err and "Traceback" not in err
    assert len(err) < 2000  # the value is named, not echoed


def test_an_unwritable_output_is_refused_before_any_work(tmp_path, capsys):
    code, err = run(["run", "--output", str(tmp_path / ("n" * 300))], capsys)  # a name too long for the file system
    assert code == 2 and "cannot be written" in err


def test_the_campaign_exit_status_tells_failure(monkeypatch, tmp_path, capsys):
    import mhwarp.cli as cli  # where the command looks the campaign up
    monkeypatch.setattr(cli, "run_campaign", lambda *a, **k: ({"S00_p1MPa": {}}, {"S24_p1MPa": "boom"}))
    code, err = run(["campaign", "--output", str(tmp_path)], capsys)
    assert code == 1 and "1 of 2 runs failed (S24_p1MPa)" in err


def test_resuming_before_the_shear_starts_a_new_series(finished_run, tmp_path):
    import shutil
    out, device = finished_run
    copy = tmp_path / "again"
    shutil.copytree(out, copy)
    before = (copy / "vtk" / "particles.pvd").read_text().count("<DataSet")
    assert main(["resume", str(copy / "checkpoints" / "bond.h5"), "--device", device]) == 0
    assert (copy / "vtk" / "particles.pvd").read_text().count("<DataSet") == before  # replaced, not appended


def test_a_stage_short_of_its_goal_is_one_line(tmp_path, capsys):
    """Consolidation that cannot balance in its steps: exit 1, one line naming the setting."""
    scene = tmp_path / "short.toml"
    scene.write_text(SMALL_SCENE + "\n[consolidation]\nconsolidation_max_steps = 1\n")
    code, err = run(["run", str(scene), "--particles", "40", "--final-strain", "0.0008", "--output",
                     str(tmp_path / "run")], capsys)
    assert code == 1 and "consolidation did not reach force balance" in err and "consolidation_max_steps" in err
    assert "Traceback" not in err


def test_api_values_are_numbers_not_strings():
    import mhwarp
    for make in (lambda: mhwarp.LinearContact(rolling="0.1"), lambda: mhwarp.LinearContact(normal_stiffness="3e8"),
                 lambda: mhwarp.LinearContact(friction=True)):
        with pytest.raises(mhwarp.SceneError, match="is not a number"):
            make()
    for period in (2.5, True, "3"):
        with pytest.raises(ValueError, match="whole number of steps"):
            mhwarp.Periodic(period)


def test_warnings_are_one_line(tmp_path, capsys):
    """An ignored setting and an extrapolating hydrate state warn in one line each, without
    the source line Python's warnings print by default."""
    scene = tmp_path / "w.toml"
    scene.write_text("[contact]\nrolling_stiffness = 1e8\n[bonds]\ntemperature = 12.0\n")
    code, err = run(["check", str(scene)], capsys)
    lines = [line for line in err.splitlines() if line]
    assert code == 0 and len(lines) == 2 and all(line.startswith("mhwarp: warning: ") for line in lines), err
    assert "act only with contact.rolling_coefficient > 0" in err and "extrapolate" in err


def test_printed_scene_read_in_part_ends_quietly(monkeypatch):
    """`mhwarp default | head`: the reader has gone away, so writing fails with a broken
    pipe; mhwarp ends with status 0 and no traceback."""
    import os
    import sys

    read, write = os.pipe()
    os.close(read)  # the reader is gone: every write raises BrokenPipeError
    out = os.fdopen(write, "w", buffering=1)
    monkeypatch.setattr(sys, "stdout", out)
    assert main(["default"]) == 0
    out.close()


def test_bad_bond_pairs_and_pair_evaluation_are_refused_by_name():
    import mhwarp
    from mhwarp.errors import SceneError
    position = np.array([[0.0, 0.0], [0.002, 0.0], [0.004, 0.0]])
    scene = mhwarp.Scene(position=position, radius=np.full(3, 0.001), precision="float64")
    with pytest.raises(ValueError, match="disk index -1 is negative"):
        mhwarp.Bonds(pairs=[(-1, 1), (0, 1)], beta=0.5)  # -1 would be disk 2 to numpy
    scene.bonds = mhwarp.Bonds(pairs=[(0, 5)], beta=0.5)
    with pytest.raises(SceneError, match="'bonds.pairs': names disk 5, but the scene has 3 disks"):
        mhwarp.Simulation(scene, device="cpu")
    scene.bonds = None
    for value in ("False", 2, "no"):
        with pytest.raises(ValueError, match="half_pairs = "):
            mhwarp.Simulation(scene, device="cpu", half_pairs=value)


@pytest.mark.parametrize("text, field, words", [
    # a gradation is checked as the sizes it gives (issue 29: it skipped every diameter check)
    ("[specimen]\ngradation = [[0.06, 0.0], [0.09, 1.0]]\n[shear]\nstrain_rate = 0.5\n", "shear.strain_rate",
     "inertial number 1.93e-03"),
    ("[specimen]\ngradation = [[0.002, 0.0], [0.003, 1.0]]\n[bonds]\nbond_gap_tolerance = 0.002\n",
     "bonds.bond_gap_tolerance", "half the smallest diameter (0.001 m)"),
    ("[specimen]\ngradation = [[0.006, 0.0], [1e308, 1.0]]\n", "specimen.gradation", "above 1 m"),
    ("[specimen]\ngradation = [[0.001, 0.0], [0.009, 1.0]]\n",
     "contact.normal_stiffness", "overlap"),
])
def test_a_gradation_is_checked_as_the_sizes_it_gives(tmp_path, capsys, text, field, words):
    scene = tmp_path / "g.toml"
    scene.write_text(text)
    code, err = run(["check", str(scene)], capsys)
    assert code == 2 and field in err and words in err and "Traceback" not in err, err


def test_a_gradation_gives_the_estimate_of_its_sizes():
    """The same uniform sizes as a gradation and as diameters: the same sizes, step and
    inertial number (the estimate read diameter_min/max, 10x off for the gradation above)."""
    from mhwarp.biaxial import BiaxialConfig
    given = BiaxialConfig(diameter_min=0.06, diameter_max=0.09, strain_rate=0.05)
    graded = BiaxialConfig(gradation=[[0.06, 0.0], [0.09, 1.0]], strain_rate=0.05)
    assert graded.grain_sizes() == pytest.approx(given.grain_sizes(), rel=1e-12)
    assert graded.shear_steps_estimate() == pytest.approx(given.shear_steps_estimate(), rel=1e-12)
    default = BiaxialConfig(gradation=[[0.06, 0.0], [0.09, 1.0]], strain_rate=0.05, diameter_min=0.001)
    assert default.shear_steps_estimate() == pytest.approx(given.shear_steps_estimate(), rel=1e-12)


@pytest.mark.parametrize("text, field", [
    ("[shear]\nstrain_rate = 5e-324\n", "shear.strain_rate"),
    ("[shear]\nstrain_rate = 2.2e-308\n", "shear.strain_rate"),
    ("[shear]\nshear_dt_fraction = 5e-324\n", "shear.shear_dt_fraction"),
    ("[specimen]\ngeneration_dt_fraction = 2.2e-308\n", "specimen.generation_dt_fraction"),
    ("[consolidation]\nconsolidation_dt_fraction = 5e-324\n", "consolidation.consolidation_dt_fraction"),
    ("[specimen]\naspect_ratio = 5e-324\n", "specimen.layers"),
    ("[specimen]\naspect_ratio = 2.2e-308\n", "specimen.layers"),
    ("[shear]\nframe_every_strain = 5e-324\n", "shear.frame_every_strain"),
    ("[shear]\ncheckpoint_every_strain = 5e-324\n", "shear.checkpoint_every_strain"),
    ("[shear]\nrecord_every_strain = 2.2e-308\n", "shear.record_every_strain"),
])
def test_values_at_the_edge_of_floats_are_refused_by_check(tmp_path, capsys, text, field):
    """What they imply (dt, step counts, intervals) is checked before any work: not a
    ZeroDivision, Overflow or NaN traceback inside a stage."""
    scene = tmp_path / "edge.toml"
    scene.write_text(text)
    code, err = run(["check", str(scene)], capsys)
    assert code == 2 and field in err and "Fix:" in err and "Traceback" not in err, err
    assert err.count("\n") == 1


def restamp_all(path):
    """Remake every checksum of a checkpoint (a crafted file)."""
    import h5py

    from mhwarp.io.checkpoint import _attrs_checksum, _checksum
    with h5py.File(path, "r+") as f:
        f.visititems(lambda name, obj: obj.attrs.__setitem__("crc32", _checksum(obj[()]))
                     if isinstance(obj, h5py.Dataset) else None)
        f.attrs["attrs_crc32"] = _attrs_checksum(f)


def edit_extra(change):
    def edit(f):
        import json
        extra = json.loads(f["extra"].attrs["json"])
        f["extra"].attrs["json"] = json.dumps(change(extra))
    return edit


def flip_extra_bit(f):
    text = bytearray(f["extra"].attrs["json"].encode())
    text[0] ^= 0x04  # '{' becomes a character no JSON starts with
    f["extra"].attrs["json"] = text.decode()


def nan_position(f):
    data = f["scene"]["position"][()]
    data[3, 0] = np.nan
    f["scene"]["position"][...] = data


def retype(f):
    data = f["state"]["bond_intact"][()]
    del f["state"]["bond_intact"]
    f["state"].create_dataset("bond_intact", data=data.view(np.uint8))  # the same bytes, another type
    f["state"]["bond_intact"].attrs["crc32"] = __import__("zlib").crc32(data.tobytes())  # a bytes-only CRC


def swap_ends(f):
    f["model"].move("bond_a", "bond_swap")
    f["model"].move("bond_b", "bond_a")
    f["model"].move("bond_swap", "bond_b")


@pytest.mark.parametrize("edit, restamp, message", [
    (flip_extra_bit, False, "fail their checksum"),  # was a JSONDecodeError traceback: parsed before verified
    (edit_extra(lambda e: [1, 2]), True, "/extra is not a JSON object"),
    (edit_extra(lambda e: dict(e, records={"step": [0], "q": [float("nan")]})), True,
     "records.q is not a list of finite numbers"),
    (edit_extra(lambda e: dict(e, stage=7)), True, "stage = 7 is not one of"),
    (edit_extra(lambda e: dict(e, records=[1])), True, "records is not a JSON object"),
    (nan_position, True, "'position': entry 3 is not finite"),
    (retype, False, "fail their checksum"),  # the checksum covers the dtype and shape, not the bytes alone
    (swap_ends, False, "fail their checksum"),  # each keeps its own CRC: the layout's CRC covers where it is
])
def test_checkpoint_contents_are_verified_before_use(finished_run, tmp_path, capsys, edit, restamp, message):
    import shutil

    import h5py
    out, device = finished_run
    path = tmp_path / "bond.h5"
    shutil.copy(out / "checkpoints" / "bond.h5", path)
    with h5py.File(path, "r+") as f:
        edit(f)
    if restamp:
        restamp_all(path)
    code, err = run(["resume", str(path), "--device", device], capsys)
    assert code == 2 and message in err and "Traceback" not in err, err
    assert err.count("\n") == 1


def test_a_run_stopped_at_its_very_end_is_finished_by_resume(finished_run, tmp_path, capsys):
    """The last stage's checkpoint is written (finished) before results.h5, summary.json,
    the plots and the last stage frame: a stop in between left a run resume refused
    ('nothing to resume'). Resume now writes what is missing, and only then refuses."""
    import shutil

    import h5py
    out, device = finished_run
    copy = tmp_path / "stopped"
    shutil.copytree(out, copy)
    summary = (copy / "summary.json").read_text()
    for name in ("summary.json", "stress_strain.png", "broken_bonds.png"):
        (copy / name).unlink(missing_ok=True)
    with h5py.File(copy / "results.h5", "r+") as f:  # as a shear checkpoint's rewrite leaves it
        f.attrs["status"] = "running"
    stages_pvd = copy / "vtk-stages" / "particles.pvd"
    frames = stages_pvd.read_text().count("<DataSet")
    assert main(["resume", str(copy / "checkpoints" / "shear.h5"), "--device", device]) == 0
    with h5py.File(copy / "results.h5", "r") as f:
        assert f.attrs["status"] == "complete"
        assert int(f["particles/all/position/step"][0]) == __import__("json").loads(summary)["shear_start_step"]
    assert (copy / "summary.json").exists() and (copy / "stress_strain.png").exists()
    assert stages_pvd.read_text().count("<DataSet") == frames  # the last stage frame once
    code, err = run(["resume", str(copy / "checkpoints" / "shear.h5"), "--device", device], capsys)
    assert code == 2 and "the run is complete" in err


def kill_after_the_first_shear_checkpoint(monkeypatch, at_strain):
    """Ctrl-C as the first shear frame beyond ``at_strain`` is written."""
    from mhwarp.io.vtk import VTKSeries
    original = VTKSeries.write_sim

    def write_sim(self, sim, **kwargs):
        if self.dir.name == "vtk" and (kwargs.get("fields") or {}).get("axial_strain", 0.0) > at_strain:
            raise KeyboardInterrupt
        return original(self, sim, **kwargs)
    monkeypatch.setattr(VTKSeries, "write_sim", write_sim)


def test_a_resumed_shear_writes_each_frame_once_and_keeps_its_start(tmp_path, capsys, monkeypatch, device):
    """Frames written after the checkpoint are written again by the resume: one .pvd entry
    each, times increasing (they were duplicated); results.h5 lost (killed while it was
    written after the first shear checkpoint) gets the shear's start snapshot back from the
    checkpoint before the shear; .partial files a kill left are removed."""
    import xml.etree.ElementTree as ET

    import h5py
    scene = tmp_path / "small.toml"
    # checkpoints at 0.0006 and 0.0012, frames every 0.0002: two frames (0.0008, 0.0010)
    # written after the first checkpoint when the run is stopped at the frame of 0.0012
    scene.write_text(SMALL_SCENE.replace("checkpoint_every_strain = 0.0004", "checkpoint_every_strain = 0.0006"))
    out = tmp_path / "run"
    with monkeypatch.context() as patch:
        kill_after_the_first_shear_checkpoint(patch, at_strain=0.00105)
        code, err = run(["run", str(scene), "--particles", "40", "--final-strain", "0.0016", "--device", device,
                         "--output", str(out)], capsys)
    assert code == 130 and err.split("Resume with: mhwarp resume ")[1].strip().endswith("shear.h5")
    (out / "results.h5").unlink()  # lost while it was being rewritten
    (out / ".results.h5.partial").write_bytes(b"half")
    (out / "checkpoints" / ".shear.h5.partial").write_bytes(b"half")
    assert main(["resume", str(out / "checkpoints" / "shear.h5"), "--device", device]) == 0
    for pvd in (out / "vtk").glob("*.pvd"):
        entries = [(float(d.get("timestep")), d.get("file")) for d in ET.parse(pvd).getroot().iter("DataSet")]
        names = [name for _, name in entries]
        assert len(names) == len(set(names)), pvd.name
        assert all(a[0] < b[0] for a, b in zip(entries, entries[1:])), pvd.name
        assert sorted(names) == sorted(f"{pvd.stem}/{p.name}" for p in (out / "vtk" / pvd.stem).glob("*.vtp"))
    summary = __import__("json").loads((out / "summary.json").read_text())
    with h5py.File(out / "results.h5", "r") as f:
        steps = f["particles/all/position/step"][()]
    assert steps[0] == summary["shear_start_step"] and len(steps) == 2
    assert not list(out.rglob("*.partial"))


def test_a_run_folder_belongs_to_one_process(finished_run, tmp_path, capsys):
    """A folder locked by a live process is refused to run and resume, before any work; a
    lock file left by a dead process is taken over."""
    import shutil
    import subprocess
    import sys
    out, device = finished_run
    copy = tmp_path / "held"
    shutil.copytree(out, copy)
    holder = subprocess.Popen([sys.executable, "-c", (
        "import fcntl, os, sys, time\n"
        f"fd = os.open({str(copy / '.mhwarp.lock')!r}, os.O_RDWR | os.O_CREAT)\n"
        "fcntl.flock(fd, fcntl.LOCK_EX); os.write(fd, str(os.getpid()).encode())\n"
        "print('held', flush=True); sys.stdin.read()\n")], stdout=subprocess.PIPE, stdin=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        before = sorted(p.name for p in copy.iterdir())
        scene = tmp_path / "small.toml"
        scene.write_text(SMALL_SCENE)
        code, err = run(["run", str(scene), "--particles", "40", "--output", str(copy), "--overwrite", "--device",
                         device], capsys)
        assert code == 2 and f"in use by another mhwarp process (pid {holder.pid}" in err and "Traceback" not in err
        code, err = run(["resume", str(copy / "checkpoints" / "bond.h5"), "--device", device], capsys)
        assert code == 2 and f"pid {holder.pid}" in err
        assert sorted(p.name for p in copy.iterdir()) == before  # --overwrite removed nothing
    finally:
        holder.kill()
        holder.wait()
    # the holder is dead: its lock file (with its pid) is stale and taken over
    assert (copy / ".mhwarp.lock").read_text().strip() == str(holder.pid)
    (copy / "summary.json").unlink()
    assert main(["resume", str(copy / "checkpoints" / "shear.h5"), "--device", device]) == 0


def test_resume_into_a_folder_it_cannot_write_is_one_line(finished_run, monkeypatch, capsys):
    import mhwarp.biaxial.folder as folder  # where a run takes its folder
    out, device = finished_run

    def read_only(path):
        raise PermissionError(13, "Permission denied")
    monkeypatch.setattr(folder, "hold_run_folder", read_only)
    code, err = run(["resume", str(out / "checkpoints" / "bond.h5"), "--device", device], capsys)
    assert code == 2 and "cannot be written (Permission denied)" in err and "copy the run folder" in err


def test_view_of_a_read_only_run_writes_its_script_elsewhere(tmp_path, monkeypatch):
    from pathlib import Path

    from mhwarp import view
    original = Path.write_text

    def write_text(self, *args, **kwargs):
        if self.parent == tmp_path:
            raise PermissionError(13, "Permission denied", str(self))
        return original(self, *args, **kwargs)
    monkeypatch.setattr(Path, "write_text", write_text)
    script = view.write_script(tmp_path)
    assert script.exists() and script.parent != tmp_path and str(tmp_path) in script.read_text()


@pytest.mark.parametrize("output", ["..", "{cwd}", "{long}"])
def test_outputs_that_are_not_a_run_folder_are_refused_before_work(tmp_path, monkeypatch, capsys, output):
    monkeypatch.chdir(tmp_path)
    long = "/".join(["d" * 200] * 20)  # 4,019 characters: its outputs would pass PATH_MAX
    code, err = run(["run", "--output", output.format(cwd=tmp_path, long=long)], capsys)
    assert code == 2 and "--output" in err and "Traceback" not in err, err
    assert ("not a folder of its own" in err) if output != "{long}" else ("shorter folder path" in err)
    assert not (tmp_path / ("d" * 200)).exists()


def test_check_of_a_pipe_or_a_device_is_refused(tmp_path, capsys):
    import os
    fifo = tmp_path / "scene.fifo"
    os.mkfifo(fifo)
    for path in (fifo, "/dev/zero"):
        code, err = run(["check", str(path)], capsys)  # a FIFO blocked the read, /dev/zero never ended it
        assert code == 2 and "not a regular file" in err


@pytest.mark.skipif(not __import__("os").path.exists("/dev/full"), reason="needs /dev/full (Linux)")
def test_default_onto_a_full_device_is_one_line(monkeypatch, capsys):
    import contextlib
    import sys
    full = open("/dev/full", "w")
    try:
        monkeypatch.setattr(sys, "stdout", full)
        code = main(["default"])
        err = capsys.readouterr().err
    finally:
        monkeypatch.undo()
        with contextlib.suppress(OSError):
            full.close()
    assert code == 1 and "No space left on device" in err and "Traceback" not in err


def test_a_disk_too_small_for_the_run_is_refused_before_any_work(tmp_path, monkeypatch, capsys, device):
    import mhwarp.io.files as files
    monkeypatch.setattr(files, "free_bytes", lambda folder: 1_000_000)  # a 1 MB disk
    scene = tmp_path / "small.toml"
    scene.write_text(SMALL_SCENE)
    code, err = run(["run", str(scene), "--particles", "200", "--device", device, "--output", str(tmp_path / "r")],
                    capsys)
    assert code == 2 and "--output" in err and "1 MB free" in err and err.count("\n") == 1, err
    assert not (tmp_path / "r" / "checkpoints").exists()


@pytest.mark.parametrize("fill", ["before_results", "inside_a_write"])
def test_a_disk_that_fills_during_a_resume_is_one_line(finished_run, tmp_path, monkeypatch, capsys, fill):
    """The disk fills: one line and the way on (was ~600 lines of h5py tracebacks, then a
    segfault); no temporary file left, no old summary beside a results.h5 'running'; a
    resume once there is room finishes the run."""
    import errno
    import shutil

    import mhwarp.io.files as files
    out, device = finished_run
    copy = tmp_path / "full"
    shutil.copytree(out, copy)
    with monkeypatch.context() as patch:
        if fill == "before_results":  # room for the first shear checkpoint, none for results.h5 after it
            calls = []
            patch.setattr(files, "free_bytes", lambda folder: calls.append(folder) or (10**12 if len(calls) < 2
                                                                                         else 1000))
        else:  # the disk fills inside a write (an HDF5 file, a frame): the rename never comes
            def full(tmp, final):
                raise OSError(errno.ENOSPC, "No space left on device", str(tmp))
            patch.setattr(files, "replace_atomically", full)
        code, err = run(["resume", str(copy / "checkpoints" / "bond.h5"), "--device", device], capsys)
    said = [line for line in err.splitlines() if line.startswith("mhwarp:")]  # besides the stage's progress
    assert code == 1 and len(said) == 1 and ("No space left on device" in said[0] or "is full" in said[0]), err
    assert "Resume with: mhwarp resume" in said[0] and "Traceback" not in err
    assert not list(copy.rglob("*.partial")) and not (copy / "summary.json").exists()
    hint = err.split("Resume with: mhwarp resume ")[1].strip()
    assert main(["resume", hint, "--device", device]) == 0
    assert (copy / "summary.json").exists()


@pytest.mark.parametrize("variable", ["WARP_CACHE_PATH", "MPLBACKEND"])
def test_an_environment_that_would_fail_the_end_of_a_run_is_refused_first(tmp_path, monkeypatch, capsys, variable):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setenv(variable, str(blocker / "cache") if variable == "WARP_CACHE_PATH" else "banana")
    if variable == "WARP_CACHE_PATH":
        import warp as wp
        monkeypatch.setattr(wp.config, "kernel_cache_dir", None)
    code, err = run(["run", "--output", str(tmp_path / "r")], capsys)
    assert code == 2 and variable in err and "Fix:" in err and err.count("\n") == 1, err
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("change, field", [
    (dict(density=True), "'density': holds true/false values"),
    (dict(density="2650"), "'density': holds text values"),
    (dict(position=np.array([[0.0, 0.0], [0.01, 0.0]]) + 0j), "'position': holds complex values"),
    (dict(velocity=[["1", "0"], ["0", "0"]]), "'velocity': holds text values"),
    (dict(radius=np.array([1e-200, 0.003])), "'radius': disk 0"),  # a mass of 0 in float64
    (dict(local_damping="0.5"), "'local_damping': '0.5' is not a number"),
    (dict(position=np.array([[0.0, np.nan], [0.01, 0.0]])), "'position': entry 0 is not finite"),
])
def test_api_scene_arrays_are_real_numbers(change, field):
    """The Python API refuses what the command line refuses: numpy no longer casts True,
    "2650" or 1+2j into a scene."""
    import mhwarp
    arguments = dict(position=np.array([[0.0, 0.0], [0.01, 0.0]]), radius=np.array([0.003, 0.003]))
    arguments.update(change)
    with pytest.raises(mhwarp.SceneError, match=__import__("re").escape(field)):
        mhwarp.Scene(**arguments)


@pytest.mark.parametrize("change, field", [
    (dict(dt="1e-8"), "'dt': '1e-8' is not a positive number"), (dict(dt=True), "'dt'"),
    (dict(dt=-1e-8), "'dt'"), (dict(graph_steps=1.5), "'graph_steps'"), (dict(use_graph="no"), "'use_graph'"),
    (dict(seed=-3), "'seed'"), (dict(rebuild="never"), "'rebuild'"), (dict(skin="0.1"), "'skin'"),
])
def test_api_simulation_arguments_are_refused_by_name(change, field):
    import mhwarp
    scene = mhwarp.Scene(position=np.array([[0.0, 0.0], [0.01, 0.0]]), radius=np.array([0.003, 0.003]))
    with pytest.raises(mhwarp.SceneError, match=__import__("re").escape(field)):
        mhwarp.Simulation(scene, device="cpu", **change)


def test_api_run_takes_whole_steps_and_set_dt_a_number():
    import mhwarp
    scene = mhwarp.Scene(position=np.array([[0.0, 0.0], [0.01, 0.0]]), radius=np.array([0.003, 0.003]))
    sim = mhwarp.Simulation(scene, device="cpu")
    for steps in (1.5, True, "10", -1):
        with pytest.raises(ValueError, match="whole number of steps"):
            sim.run(steps)
    with pytest.raises(mhwarp.SceneError, match="'dt'"):
        sim.set_dt("1e-8")
    sim.run(np.int64(2))
    assert sim.step_count == 2


def test_taking_a_run_folder_removes_only_its_own_temporary_files(tmp_path):
    """A killed writer's .partial files of the run go when its folder is taken; those of
    anything else under it (another run in a subfolder, a user's files) stay."""
    from mhwarp.io.files import hold_run_folder
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "vtk" / "particles").mkdir(parents=True)
    (run / "other" / "checkpoints").mkdir(parents=True)
    own = [run / ".results.h5.partial", run / "checkpoints" / ".shear.h5.partial",
           run / "vtk" / "particles" / ".frame_1.vtp.partial"]
    foreign = [run / "other" / "checkpoints" / ".shear.h5.partial", run / "other" / ".results.h5.partial"]
    for path in own + foreign:
        path.write_text("x")
    with hold_run_folder(run):
        pass
    assert not any(p.exists() for p in own)
    assert all(p.exists() for p in foreign)


def test_a_shear_checkpointed_before_the_coordination_fix_is_not_resumed():
    """Records without `coordination` (a shear checkpointed when coordination_contacts still
    counted bonded contacts twice) are refused in one line, not continued with mixed meanings."""
    from types import SimpleNamespace

    from mhwarp.biaxial.stages import Shear, ShearRun
    from mhwarp.errors import StageError
    pipeline = SimpleNamespace(config=None, records={"axial_strain": [0.01], "coordination_contacts": [7.4]})
    with pytest.raises(StageError, match="checkpointed by an older mhwarp"):
        ShearRun(pipeline, None, resume={"width0": 0.4, "height0": 0.8, "start_step": 0}, stage=Shear())
