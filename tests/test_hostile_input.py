"""Bad input is refused in one line before any work, and never mixes or loses results."""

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
