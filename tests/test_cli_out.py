"""Missing output folders, handled one way (issue 19, item 9): every command's ``--out``
may name folders that do not exist yet, and they are created as ``mkdir -p`` would
(``cli/_io.make_parent``, through ``check_output_file`` / ``check_output_dir``); a
parent that is a file is refused by name, before any compute."""

import importlib
import inspect
import json

import pytest

from camobs_jax._errors import CamobsInputError
from camobs_jax.cli import _COMMANDS, build_parser, main
from camobs_jax.cli._io import check_output_dir, check_output_file


def test_a_file_outputs_missing_folders_are_created(tmp_path):
    out = tmp_path / "a" / "b" / "r.json"
    assert check_output_file(str(out)) == str(out)
    assert out.parent.is_dir() and not out.exists()


def test_a_folder_outputs_missing_parents_are_created(tmp_path):
    out = tmp_path / "sweeps" / "x"
    check_output_dir(str(out))
    assert out.parent.is_dir() and not out.exists()   # the folder itself: the command's to fill


def test_a_parent_that_is_a_file_is_refused_by_name(tmp_path):
    f = tmp_path / "f.txt"
    f.write_text("")
    for check in (check_output_file, check_output_dir):
        with pytest.raises(CamobsInputError, match=f"--out .*: '{f}' is a file, not a folder"):
            check(str(f / "x" / "y"))


def test_every_command_with_an_out_checks_it_with_the_shared_helpers():
    """No command handles its --out folder its own way (the sweep refused a missing
    ``sweeps/`` while plot, figures and tune created it)."""
    sub = next(a for a in build_parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    modules = {importlib.import_module(f"camobs_jax.cli.{m}") for m in _COMMANDS}
    with_out = {name for name, p in sub.choices.items() if any("--out" in a.option_strings for a in p._actions)}
    assert {"sweep", "figures", "tune", "plot", "simulate", "estimate"} <= with_out
    for name in with_out:
        handler = sub.choices[name].get_default("func")
        module = next(m for m in modules if m.__name__ == handler.__module__)
        source = inspect.getsource(module)
        assert "check_output_file(" in source or "check_output_dir(" in source, name


def test_export_into_missing_folders(tmp_path, capsys):
    result = tmp_path / "R.json"
    result.write_text(json.dumps({"fx": 700, "fy": 700, "u0": 390, "v0": 290, "image_size": [780, 582],
                                  "status": "successful"}))
    out = tmp_path / "new" / "deeper" / "cam.yaml"
    assert main(["export", str(result), "--format", "opencv", "--out", str(out)]) == 0
    assert out.is_file() and "camera_matrix" in out.read_text()
    assert main(["export", str(result), "--format", "opencv", "--out", str(result / "cam.yaml")]) == 2
    assert "is a file, not a folder" in capsys.readouterr().err
