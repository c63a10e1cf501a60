"""No traceback reaches a user (issue 19, item 7): each bad input below exits 2 with
one line that names the problem. Most run ``camobs-jax`` in this process (a traceback
would be an exception here); the read-only folder and the closed pipe need a process
of their own. Nothing here compiles a program."""

import json
import os
import pathlib
import shutil
import subprocess
import sys

import numpy as np
import pytest

from camobs_jax.cli import main

ROOT = pathlib.Path(__file__).resolve().parents[1]
KARMA = ROOT / "tests" / "data" / "gopro-karma" / "karma.mp4"
CONFIG = (ROOT / "examples" / "experiment1.toml").read_text()
SWEEP_SPEC = CONFIG + '\n[sweep]\ntrajectories = 1\n[sweep.axes]\n"observer.gain_scale" = [0.5, 2.0]\n'
NOT_UTF8 = b'[camera]\nfx = "\xff\xfe"\n'


@pytest.fixture(autouse=True)
def _keep_xla_flags(monkeypatch):
    # `sweep` sets XLA_FLAGS for its own backend; keep this process's as it was.
    monkeypatch.setenv("XLA_FLAGS", os.environ.get("XLA_FLAGS", ""))


def _fails(capsys, *argv, match):
    """Run the command; it must return 2 and print one line on stderr containing every ``match``."""
    code = main([str(a) for a in argv])
    err = capsys.readouterr().err.strip()
    assert code == 2, f"exit {code}: {err}"
    assert len(err.splitlines()) == 1, err
    for m in [match] if isinstance(match, str) else match:
        assert m in err, f"{m!r} not in {err!r}"
    return err


def _command(kind, path, tmp_path):
    return {"simulate": ["simulate", path, "--out", tmp_path / "run.npz"],
            "sweep": ["sweep", path, "--out", tmp_path / "sw", "--no-progress"],
            "tune": ["tune", path, "--out", tmp_path / "tu", "--no-progress"]}[kind]


@pytest.mark.parametrize("kind", ["simulate", "sweep", "tune"])
def test_a_config_that_is_not_utf8_or_a_folder(kind, tmp_path, capsys):
    bad = tmp_path / "latin.toml"
    bad.write_bytes(NOT_UTF8)
    _fails(capsys, *_command(kind, bad, tmp_path), match=[str(bad), "not UTF-8", "0xff"])
    folder = tmp_path / "folder.toml"
    folder.mkdir()
    _fails(capsys, *_command(kind, folder, tmp_path), match=f"{folder} is a folder, not a TOML file")


def test_simulate_given_a_run_npz(tmp_path, capsys):
    run = tmp_path / "run.npz"
    np.savez(run, t=np.arange(3.0))
    _fails(capsys, "simulate", run, "--out", tmp_path / "again.npz",
           match=[str(run), "is an NPZ/zip file, not a TOML config", "camobs-jax plot"])
    _fails(capsys, "simulate", tmp_path / "missing.npz", "--out", tmp_path / "x.npz", match="no such file")


def test_a_csv_that_is_not_utf8_or_a_folder(tmp_path, capsys):
    bad = tmp_path / "gyro.csv"
    bad.write_bytes(b"t,omega_x,omega_y,omega_z\n0,\xff,0,0\n")
    _fails(capsys, "estimate", bad, "--image-size", 640, 480, "--out", tmp_path / "r.json",
           match=[str(bad), "not UTF-8"])
    _fails(capsys, "track", KARMA, "--gyro", bad, "--out", tmp_path / "tr.npz", "--no-progress",
           match=[str(bad), "not UTF-8"])
    folder = tmp_path / "dir.csv"
    folder.mkdir()
    _fails(capsys, "estimate", folder, "--image-size", 640, 480, "--out", tmp_path / "r.json",
           match=f"{folder} is a folder")
    _fails(capsys, "track", KARMA, "--gyro", folder, "--out", tmp_path / "tr.npz", "--no-progress",
           match=str(folder))


def test_pickled_arrays_are_never_loaded(tmp_path, capsys):
    objects = np.array([{"a": 1}], dtype=object)
    tracks = tmp_path / "tracks.npz"
    np.savez(tracks, t=np.arange(3.0), omega=np.zeros((3, 3)), pixels=objects, image_size=np.array([640, 480]))
    _fails(capsys, "estimate", tracks, "--out", tmp_path / "r.json",
           match=[str(tracks), "'pixels'", "pickle", "never loaded"])
    run = tmp_path / "run.npz"
    np.savez(run, t=np.arange(3.0), intrinsics_hat=np.zeros((3, 4)), intrinsics_true=objects,
             output_error=np.zeros(3))
    _fails(capsys, "plot", run, match=[str(run), "'intrinsics_true'", "pickle", "never loaded"])


def test_a_video_without_a_motion_track_as_gyro(tmp_path, capsys):
    cv2 = pytest.importorskip("cv2")
    plain = tmp_path / "plain.mp4"
    w = cv2.VideoWriter(str(plain), cv2.VideoWriter_fourcc(*"mp4v"), 30, (64, 48))
    for i in range(10):
        w.write(np.full((48, 64, 3), 20 * i, np.uint8))
    w.release()
    _fails(capsys, "track", KARMA, "--gyro", plain, "--out", tmp_path / "tr.npz", "--no-progress",
           match=[str(plain), "no motion track"])


def test_figures_estimators(tmp_path, capsys):
    _fails(capsys, "figures", "--out", tmp_path, "--estimators", ",", match="names no estimator")
    _fails(capsys, "figures", "--out", tmp_path, "--estimators", "ekf,ekff",
           match="unknown estimator 'ekff' (did you mean 'ekf'?)")


def test_plot_out_an_existing_file(tmp_path, capsys):
    run = tmp_path / "run.npz"
    np.savez(run, t=np.arange(3.0))
    (tmp_path / "fig.png").write_bytes(b"png")
    _fails(capsys, "plot", run, "--out", tmp_path / "fig.png", match="exists and is not a folder")
    _fails(capsys, "plot", tmp_path, "--out", tmp_path / "fig.png", match="exists and is not a folder")
    assert (tmp_path / "fig.png").read_bytes() == b"png"


def test_typos_name_the_typo_and_the_likely_key(tmp_path, capsys):
    for old, new, match in [("fx = 710.0", "fxx = 710.0", "[camera] fxx: unknown key (did you mean 'fx'?)"),
                            ("duration = 10.0", "duraton = 10.0", "duraton: unknown key for 'paper' "
                                                                  "(did you mean 'duration'?)"),
                            ('kind = "fang2011"', 'kind = "ekff"', "got 'ekff' (did you mean 'ekf'?)")]:
        assert old in CONFIG
        cfg = tmp_path / "typo.toml"
        cfg.write_text(CONFIG.replace(old, new))
        _fails(capsys, "simulate", cfg, "--out", tmp_path / "run.npz", match=match)
    with pytest.raises(SystemExit) as exc:
        main(["estimate", str(tmp_path / "t.npz"), "--method", "bach", "--out", str(tmp_path / "r.json")])
    assert exc.value.code == 2 and "invalid choice: 'bach' (did you mean 'batch'?)" in capsys.readouterr().err


# --- in processes of their own ---

def _cli_process(*argv):
    env = dict(os.environ, PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu")
    code = "import sys; from camobs_jax.cli import main; sys.exit(main())"
    return subprocess.Popen([sys.executable, "-c", code, *map(str, argv)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _read_only(folders, on: bool) -> bool:
    """Make folders read-only: mode 0o555, and for root (whom modes do not stop) the
    immutable attribute. False where that cannot be had."""
    ok = True
    for f in folders:
        if on:
            f.chmod(0o555)
        if os.geteuid() == 0:
            ok = shutil.which("chattr") is not None and subprocess.run(
                ["chattr", "+i" if on else "-i", str(f)], capture_output=True).returncode == 0 and ok
        if not on:
            f.chmod(0o755)
    return ok


def test_a_read_only_sweep_folder(tmp_path):
    import tomllib

    from camobs_jax.sweeps import parse_sweep
    from camobs_jax.sweeps._driver import _open_plan

    spec = tmp_path / "spec.toml"
    spec.write_text(SWEEP_SPEC)
    out = tmp_path / "ro"
    _open_plan(parse_sweep(tomllib.loads(SWEEP_SPEC)), out, 1, None, overwrite=False)
    (out / "chunks").mkdir()
    folders = [out / "chunks", out]
    try:
        if not _read_only(folders, True):
            pytest.skip("cannot make a folder read-only for root here (no chattr +i)")
        p = _cli_process("sweep", spec, "--out", out, "--no-progress")
        o, e = p.communicate(timeout=120)
    finally:
        _read_only(folders, False)
    e = e.decode().strip()
    assert p.returncode == 2 and len(e.splitlines()) == 1, e
    assert f"the sweep folder {out} is read-only" in e
    assert sorted(q.name for q in out.iterdir()) == ["chunks", "sweep.json"]   # nothing written


def test_output_cut_short_by_its_reader_ends_quietly(tmp_path):
    result = tmp_path / "RESULT.json"
    result.write_text(json.dumps({"fx": 700.0, "fy": 700.0, "u0": 320.0, "v0": 240.0, "image_size": [640, 480],
                                  "status": "successful"}))
    p = _cli_process("export", result, "--format", "opencv", "--out", tmp_path / "cam.yaml")
    p.stdout.close()                    # as `| head` does once it has what it wants
    with p.stderr:
        err = p.stderr.read().decode()
    p.wait(timeout=120)
    assert p.returncode == 2 and err == ""
    assert (tmp_path / "cam.yaml").is_file()    # the work was done; only its report had no reader


def test_sweep_spec_typos_and_axes(tmp_path, capsys):
    spec = tmp_path / "spec.toml"
    for text, match in [(SWEEP_SPEC.replace("trajectories = 1", "trajectories = 1\nsed = 3"),
                         "[sweep] sed: unknown key (did you mean 'seed'?)"),
                        (SWEEP_SPEC + "[metrics]\nepsilom = 0.02\n", "[metrics] epsilom: unknown key (did you mean "
                                                                     "'epsilon'?)"),
                        (SWEEP_SPEC.replace('"observer.gain_scale"', '"observer.gain_scael"'),
                         "gain_scael: unknown key for 'fang2011' (did you mean 'gain_scale'?)")]:
        spec.write_text(text)
        _fails(capsys, "sweep", spec, "--out", tmp_path / "sw", "--no-progress", match=match)
    assert not (tmp_path / "sw").exists()          # refused before the folder is made
