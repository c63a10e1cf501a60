"""Library errors name arguments, the command line names flags (issue 19, item 5):
``cj.estimate`` says ``square_pixels=True``, ``camobs-jax estimate`` says ``--square-pixels``."""

import argparse

import pytest

import camobs_jax as cj
from camobs_jax.cli import main
from camobs_jax.cli._io import flag_words

from .helpers import PAPER_POINTS
from .test_io import scene_arrays


@pytest.fixture(scope="module")
def tracks(tmp_path_factory):
    t, om, px = scene_arrays(PAPER_POINTS, duration=2.0, key=1, pixel_std=0.2)
    path = tmp_path_factory.mktemp("flags") / "t.npz"
    cj.save_tracks(path, cj.recording_from_arrays(t, om[:, :2], px, (780, 582)))
    return path


def test_the_library_names_its_arguments(tracks):
    rec = cj.load_tracks(tracks)
    with pytest.raises(cj.CamobsInputError, match="square_pixels=True constrain method='batch' only") as exc:
        cj.estimate(rec, "linear", square_pixels=True)
    assert "--" not in str(exc.value)
    with pytest.raises(cj.CamobsInputError, match="initial_readout= must be a finite number") as exc:
        cj.estimate(rec, "batch", rolling_shutter=True, initial_readout=-1.0)
    assert "--" not in str(exc.value)


def test_the_command_line_names_its_flags(tracks, tmp_path, capsys):
    out = str(tmp_path / "r.json")
    assert main(["estimate", str(tracks), "--method", "linear", "--square-pixels", "--out", out]) == 2
    err = capsys.readouterr().err
    assert "error: --fix and --square-pixels constrain --method batch only" in err, err
    assert main(["estimate", str(tracks), "--rolling-shutter", "--readout", "-1", "--out", out]) == 2
    err = capsys.readouterr().err
    assert "error: --readout must be a finite number > 0 (s), got -1.0" in err, err


def test_flag_words_translates_only_the_commands_arguments():
    p = argparse.ArgumentParser()
    p.add_argument("--pixel-std")
    p.add_argument("--method")
    p.add_argument("--bias", action=argparse.BooleanOptionalAction)
    msg = "pixel_std= sets the noise of method='batch'; bias=True; fx = 3; other=4; initial_readout= too"
    assert flag_words(msg, p, {"initial_readout": "--readout"}) == (
        "--pixel-std sets the noise of --method batch; --bias; fx = 3; other=4; --readout too")


def test_the_sweep_drivers_errors_in_the_commands_words():
    """run_sweep and init_distributed name their arguments; `camobs-jax sweep` says its flags."""
    import re

    from camobs_jax.cli import build_parser
    from camobs_jax.sweeps import init_distributed

    with pytest.raises(cj.CamobsInputError, match=re.escape("process_id= must be in [0, 2), got 5")) as exc:
        init_distributed("localhost:1", 2, 5)
    args = build_parser().parse_args(["sweep", "x.toml", "--out", "o"])
    assert flag_words(str(exc.value), args._parser, args.library_flags) == "--process-id must be in [0, 2), got 5"
    msg = "o holds a different sweep (its spec differs from this one); use another out_dir=, or overwrite=True to discard it"
    assert flag_words(msg, args._parser, args.library_flags).endswith("use another --out, or --overwrite to discard it")
