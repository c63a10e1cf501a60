"""Inputs that would lose data or blow up the machine are refused before any compute
(issue 16, items 3, 7 and 8): ``--out`` that is an input, sizes read before allocating
(NPZ headers, tracks x frames, trajectories, duration x fps), CSV number spellings,
non-physical gyro rates, and ``simulate`` judged against its truth."""

import json
import os
import pathlib
import subprocess
import sys
import zipfile

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import camobs_jax as cj
from camobs_jax import _gyro_log, _limits
from camobs_jax._motion import ConstantIntrinsics
from camobs_jax._recording import MAX_OMEGA
from camobs_jax._simulate import Scenario
from camobs_jax._tracks import load_tracks, save_tracks
from camobs_jax.cli import main
from camobs_jax.cli._io import check_not_input

from .helpers import PAPER_K, PAPER_POINTS

ROOT = pathlib.Path(__file__).resolve().parents[1]
NOISE_OFF = (ROOT / "examples" / "paper_noise_off.toml").read_text()
GIB = 2**30


@pytest.fixture(autouse=True)
def _default_budget(monkeypatch):
    monkeypatch.delenv(_limits.MEMORY_LIMIT_ENV, raising=False)


@pytest.fixture(scope="module")
def recording():
    sc = Scenario(ConstantIntrinsics(jnp.asarray(PAPER_K, float)), cj.PaperAngularVelocity(),
                  jnp.asarray(PAPER_POINTS + [[0.25, 0.25, 3.0]], float), (780, 582), 30.0, 2.0)
    truth = cj.check_scenario(sc)
    return cj.measure(truth, jax.random.PRNGKey(0), pixel_noise=cj.GaussianNoise(0.3))


def _bytes(path):
    return pathlib.Path(path).read_bytes()


# --- --out is never an input --------------------------------------------------------


def _refused(argv, capsys, *inputs):
    before = [_bytes(p) for p in inputs]
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.count("\n") == 1 and "error:" in err, err
    assert [_bytes(p) for p in inputs] == before       # byte for byte
    return err


def test_simulate_out_is_its_config(tmp_path, capsys):
    cfg = tmp_path / "C.toml"
    cfg.write_text(NOISE_OFF)
    err = _refused(["simulate", str(cfg), "--out", str(cfg)], capsys, cfg)
    assert f"--out '{cfg}' is the input '{cfg}': writing it would destroy the input" in err


def test_simulate_out_is_its_config_through_links(tmp_path, capsys):
    cfg = tmp_path / "C.toml"
    cfg.write_text(NOISE_OFF)
    (tmp_path / "sym.toml").symlink_to(cfg)
    os.link(cfg, tmp_path / "hard.toml")
    (tmp_path / "d").mkdir()
    for out in (tmp_path / "sym.toml", tmp_path / "hard.toml", tmp_path / "d" / ".." / "C.toml"):
        err = _refused(["simulate", str(cfg), "--out", str(out)], capsys, cfg)
        assert "is the input" in err, err
    assert "(the same file through a link)" in _refused(
        ["simulate", str(cfg), "--out", str(tmp_path / "hard.toml")], capsys, cfg)


def test_track_out_is_its_gyro_log(tmp_path, capsys):
    video, gyro = tmp_path / "V.mp4", tmp_path / "G.npz"
    video.write_bytes(b"not decoded: refused before")
    np.savez(gyro, t=np.arange(3.0))
    err = _refused(["track", str(video), "--gyro", str(gyro), "--out", str(gyro)], capsys, video, gyro)
    assert f"--out '{gyro}' is the input '{gyro}'" in err
    err = _refused(["track", str(video), "--gyro", str(gyro), "--out", str(video)], capsys, video, gyro)
    assert "is the input" in err


def test_estimate_out_is_its_tracks_helper(tmp_path, recording):
    """The helper ``estimate`` uses: the file itself, a symlink and a hard link."""
    x = tmp_path / "X.npz"
    save_tracks(x, recording)
    (tmp_path / "L.npz").symlink_to(x)
    os.link(x, tmp_path / "H.npz")
    for out in (x, tmp_path / "L.npz", tmp_path / "H.npz"):
        with pytest.raises(cj.CamobsInputError, match="is the input .*writing it would destroy the input"):
            check_not_input(str(out), str(x))
    check_not_input(str(tmp_path / "RESULT.json"), str(x))   # another file passes


def test_estimate_out_is_its_tracks(tmp_path, capsys, recording):
    x = tmp_path / "X.npz"
    save_tracks(x, recording)
    err = _refused(["estimate", str(x), "--out", str(x)], capsys, x)
    assert "is the input" in err


def test_folder_outputs_that_would_replace_the_input(tmp_path, capsys):
    """tune writes tuned.toml into --out: re-tuning DIR/tuned.toml into DIR would replace it."""
    out = tmp_path / "tuned"
    out.mkdir()
    spec = out / "tuned.toml"
    spec.write_text(NOISE_OFF)
    err = _refused(["tune", str(spec), "--out", str(out)], capsys, spec)
    assert "would overwrite the input" in err and "(the command writes tuned.toml there)" in err
    err = _refused(["sweep", str(spec), "--out", str(spec)], capsys, spec)
    assert "is the input" in err
    run = tmp_path / "run.npz"
    np.savez(run, t=np.arange(3.0))
    err = _refused(["plot", str(run), "--out", str(run)], capsys, run)
    assert "is the input" in err


# --- sizes before allocation -----------------------------------------------------------

BOMB_SHAPE = (3000, 40_000, 2)   # float64: 1.92 GB of pixels


@pytest.fixture(scope="module")
def bomb(tmp_path_factory):
    """A valid tracks NPZ of ~8 MB whose ``pixels`` member inflates to 1.92 GB, written
    by streaming (the test never holds it)."""
    path = tmp_path_factory.mktemp("bomb") / "bomb.npz"
    t, n, _ = BOMB_SHAPE
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
        for name, arr in (("t", np.arange(t) / 30.0), ("omega", np.zeros((t, 2))),
                          ("image_size", np.array([780, 582]))):
            with zf.open(name + ".npy", "w") as fh:
                np.lib.format.write_array(fh, arr)
        with zf.open("pixels.npy", "w", force_zip64=True) as fh:
            np.lib.format.write_array_header_2_0(fh, {"descr": "<f8", "fortran_order": False, "shape": BOMB_SHAPE})
            chunk = bytes(8 << 20)
            left = int(np.prod(BOMB_SHAPE)) * 8
            while left > 0:
                fh.write(chunk[: min(left, len(chunk))])
                left -= len(chunk)
    assert path.stat().st_size < 20e6
    return path


@pytest.fixture(scope="module")
def many_tracks(tmp_path_factory):
    """10,000 tracks over 301 frames, almost all missing (a small compressed file)."""
    path = tmp_path_factory.mktemp("many") / "many.npz"
    px = np.full((301, 10_000, 2), np.nan)
    np.savez_compressed(path, t=np.arange(301) / 30.0, omega=np.zeros((301, 2)), pixels=px,
                        image_size=np.array([780, 582]))
    return path


# Runs each refusal in one subprocess whose address space may grow by at most 2 GiB
# after its imports (RLIMIT_AS): an allocation of the sizes refused here cannot pass
# silently, and the peak RSS it reports shows what the refusal touched.
_WORKER = r"""
import contextlib, io, json, resource, sys
import camobs_jax.cli as cli, camobs_jax._tracks, camobs_jax._estimate, camobs_jax.sweeps, camobs_jax._run
cli.build_parser()

def vm_bytes():
    with open("/proc/self/status") as f:
        return next(int(ln.split()[1]) * 1024 for ln in f if ln.startswith("VmSize:"))

limit = vm_bytes() + 2 * 2**30
resource.setrlimit(resource.RLIMIT_AS, (limit, resource.getrlimit(resource.RLIMIT_AS)[1]))
out = {}
for name, argv in json.loads(sys.argv[1]).items():
    err = io.StringIO()
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with contextlib.redirect_stderr(err):
        try:
            rc = cli.main(argv)
        except BaseException as e:   # MemoryError and the like: reported, not hidden
            rc = repr(e)
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    out[name] = {"rc": rc, "err": err.getvalue(), "rss_growth": (rss1 - rss0) * 1024}
print(json.dumps(out))
"""


@pytest.fixture(scope="module")
def refusals(tmp_path_factory, bomb, many_tracks):
    d = tmp_path_factory.mktemp("refusals")
    (d / "long.toml").write_text(NOISE_OFF.replace("duration = 10.0", "duration = 1e7"))
    (d / "sweep.toml").write_text(NOISE_OFF + "\n[sweep]\ntrajectories = 100000000000\n")
    cases = {
        "bomb": ["estimate", str(bomb), "--out", str(d / "r.json")],
        "many_tracks": ["estimate", str(many_tracks), "--out", str(d / "r.json")],
        "duration": ["simulate", str(d / "long.toml"), "--out", str(d / "run.npz")],
        "trajectories": ["sweep", str(d / "sweep.toml"), "--out", str(d / "sweep")],
    }
    env = dict(os.environ)
    env.pop(_limits.MEMORY_LIMIT_ENV, None)
    proc = subprocess.run([sys.executable, "-c", _WORKER, json.dumps(cases)], capture_output=True, text=True,
                          env=env, cwd=ROOT, timeout=300)
    assert proc.returncode == 0, proc.stderr
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    assert not (d / "r.json").exists() and not (d / "run.npz").exists() and not (d / "sweep").exists()
    return res


def _check_refusal(res, *needles):
    assert res["rc"] == 2, res
    assert res["err"].count("\n") == 1, res["err"]
    for needle in needles:
        assert needle in res["err"], res["err"]
    assert "above the memory budget of 4 GiB" in res["err"] and "CAMOBS_JAX_MEMORY_LIMIT=" in res["err"]
    assert res["rss_growth"] < 0.5 * GIB, res       # nothing near the refused size was touched


def test_npz_bomb_is_refused_before_decompression(refusals, bomb):
    _check_refusal(refusals["bomb"], f"{bomb}: its tracks (40000 tracks x 3000 frames", "would need about ")


def test_ten_thousand_tracks_are_refused_with_the_memory_they_need(refusals, many_tracks):
    need = _limits.format_bytes(_limits.estimate_batch_bytes(301, 10_000))
    _check_refusal(refusals["many_tracks"], "10000 tracks x 301 frames", "20004x20004 matrices",
                   f"would need about {need} of memory")
    assert _limits.estimate_batch_bytes(301, 10_000) > 15.6e9      # where OpenBLAS segfaulted


def test_simulate_duration_1e7_is_refused(refusals):
    need = _limits.format_bytes(_limits.simulate_bytes(300_000_001, 4))
    _check_refusal(refusals["duration"], "[motion] duration = 1e+07 s at fps = 30 (300000001 frames) with 4 points",
                   f"would need about {need}", "shorten [motion] duration")


def test_sweep_trajectories_1e11_is_refused(refusals):
    _check_refusal(refusals["trajectories"], "[sweep] 1 point(s) x trajectories = 100000000000",
                   "run fewer trajectories")


def test_pickled_member_is_refused_unread(tmp_path):
    """An object array is refused by its header: the pickle is never loaded (it would
    create a marker file)."""
    marker = tmp_path / "unpickled"
    evil = np.empty(1, dtype=object)
    evil[0] = _Touch(marker)
    path = tmp_path / "evil.npz"
    np.savez(path, t=np.arange(20) / 30.0, omega=np.zeros((20, 2)), pixels=evil, image_size=np.array([780, 582]))
    with pytest.raises(cj.CamobsInputError, match=r"array 'pixels' holds Python objects \(a pickle"):
        load_tracks(path)
    assert not marker.exists()


class _Touch:
    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (pathlib.Path.touch, (pathlib.Path(self.path),))


def test_budget_variable_and_members_over_it(tmp_path, monkeypatch, recording):
    assert _limits.parse_bytes("8G") == 8 * GIB and _limits.parse_bytes("512M") == 512 * 2**20
    assert _limits.parse_bytes("1.5GiB") == int(1.5 * GIB) and _limits.parse_bytes("4096") == 4096
    with pytest.raises(cj.CamobsInputError, match="CAMOBS_JAX_MEMORY_LIMIT='lots': not a size"):
        _limits.parse_bytes("lots")
    npz, csv = tmp_path / "a.npz", tmp_path / "a.csv"
    save_tracks(npz, recording)
    save_tracks(csv, recording)
    monkeypatch.setenv(_limits.MEMORY_LIMIT_ENV, "100K")
    for path, size in ((npz, None), (csv, (780, 582))):
        with pytest.raises(cj.CamobsInputError, match=r"its tracks \(5 tracks x 61 frames.*above the memory budget "
                                                      r"of 100 KiB"):
            load_tracks(path, image_size=size)
    monkeypatch.setenv(_limits.MEMORY_LIMIT_ENV, "1G")
    assert load_tracks(npz).n_points == 5
    # A member larger than the budget, other than the tracks (here a raw gyro stream).
    big = tmp_path / "big.npz"
    np.savez(big, t=np.asarray(recording.ts), omega=np.asarray(recording.omega)[:, :2],
             pixels=np.asarray(recording.pixels_nan()), image_size=np.array([780, 582]),
             gyro_t=np.arange(200_000.0), gyro=np.zeros((200_000, 3)))
    monkeypatch.setenv(_limits.MEMORY_LIMIT_ENV, "4M")
    with pytest.raises(cj.CamobsInputError, match=r"reading its tracks \(decompressed; the largest, 'gyro' "
                                                  r"\(200000, 3\) float64, alone 4.58 MiB\) would need"):
        load_tracks(big)


# --- CSV spellings and physical rates ------------------------------------------------------


def _tracks_csv(tmp_path, recording, edit=None):
    path = tmp_path / "tracks.csv"
    save_tracks(path, recording)
    if edit is not None:
        lines = path.read_text().splitlines()
        row, col, cell = edit
        cells = lines[row - 1].split(",")
        cells[col] = cell
        lines[row - 1] = ",".join(cells)
        path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("cell, message", [
    ("0_00745", r"CSV row 5, column omega_x: not a plain number: '0_00745' \('_' digit separators are Python syntax, "
                r"not CSV; Python's float would read 745\)"),
    ("1_000", r"CSV row 5, column omega_x: not a plain number: '1_000'"),
    ("inf", r"CSV row 5, column omega_x: not finite \(inf\)"),
    ("Infinity", r"CSV row 5, column omega_x: not finite \(Infinity\)"),
])
def test_tracks_csv_refuses_python_only_spellings(tmp_path, recording, cell, message):
    path = _tracks_csv(tmp_path, recording, (5, 1, cell))
    with pytest.raises(cj.CamobsInputError, match=message) as info:
        load_tracks(path, image_size=(780, 582))
    assert str(path) in str(info.value)


def test_tracks_csv_keeps_plain_numbers_and_missing_cells(tmp_path, recording):
    ref = load_tracks(_tracks_csv(tmp_path, recording), image_size=(780, 582))
    w = float(ref.omega[3, 0])
    fixed = f"{w:.17f}"
    for cell in (f" {w:.17e} ", fixed.replace("0.", ".", 1) if fixed.lstrip("-").startswith("0.") else fixed):
        rec = load_tracks(_tracks_csv(tmp_path, recording, (5, 1, cell)), image_size=(780, 582))
        assert float(rec.omega[3, 0]) == pytest.approx(w, rel=1e-15)
    for cell in ("", "nan", "NaN"):   # a missing pixel stays missing
        rec = load_tracks(_tracks_csv(tmp_path, recording, (5, 3, cell)), image_size=(780, 582))
        assert not bool(rec.mask[3, 0])


def test_tracks_file_refuses_non_physical_rates(tmp_path, recording):
    path = _tracks_csv(tmp_path, recording, (5, 1, "7.45e15"))
    with pytest.raises(cj.CamobsInputError, match=r"omega: \|omega\| = 7.45e\+15 rad/s at frame 3 \(t = 0.1 s\) "
                                                  r"\(the only sample above 50 rad/s.*a gyro logged in deg/s reads "
                                                  r"57x too large"):
        load_tracks(path, image_size=(780, 582))
    npz = tmp_path / "deg.npz"   # a whole file in deg/s of a fast camera: 3 rad/s = 172 deg/s
    om = np.asarray(recording.omega)[:, :2]
    np.savez(npz, t=np.asarray(recording.ts), omega=np.degrees(om * 3.0 / np.abs(om).max()),
             pixels=np.asarray(recording.pixels_nan()), image_size=np.array([780, 582]))
    with pytest.raises(cj.CamobsInputError, match=r"samples above 50 rad/s"):
        load_tracks(npz)


def _gyro_csv(tmp_path, rows):
    path = tmp_path / "gyro.csv"
    path.write_text("t,omega_x,omega_y,omega_z\n" + "\n".join(rows) + "\n")
    return path


@pytest.mark.parametrize("cell, message", [
    ("0_00745", r"row 3, column omega_y: not a plain number: '0_00745' \('_' digit separators"),
    ("1_0", r"row 3, column omega_y: not a plain number: '1_0'"),
    ("nan", r"row 3, column omega_y: not finite \(nan\)"),
])
def test_gyro_csv_refuses_python_only_spellings(tmp_path, cell, message):
    path = _gyro_csv(tmp_path, ["0,0,0,0", f"0.005,0,{cell},0", "0.01,0,0,0"])
    with pytest.raises(cj.CamobsInputError, match=message) as info:
        _gyro_log.read_gyro_csv(path)
    assert str(path) in str(info.value)


def test_gyro_csv_plain_numbers_and_non_physical_rates(tmp_path):
    t, w = _gyro_log.read_gyro_csv(_gyro_csv(tmp_path, ["0,-1.5e-3,.5,5.", "0.005, +2E-1 ,0,-0"]))
    np.testing.assert_array_equal(w, [[-1.5e-3, 0.5, 5.0], [0.2, 0.0, 0.0]])
    path = _gyro_csv(tmp_path, ["0,0,0,0", "0.005,30,45,0", "0.01,0,0,0"])   # |ω| = 54 rad/s
    with pytest.raises(cj.CamobsInputError, match=rf"{path}: row 3: \|omega\| = 54.08 rad/s at t = 0.005 s "
                                                  r"\(the only sample above 50 rad/s.*deg/s"):
        _gyro_log.read_gyro_csv(path)
    _gyro_log.read_gyro_csv(_gyro_csv(tmp_path, ["0,0,0,0", f"0.005,{MAX_OMEGA},0,0"]))   # the limit itself passes


def test_raw_gyro_stream_refuses_non_physical_rates(tmp_path, recording):
    path = tmp_path / "g.npz"
    gt = np.linspace(-0.1, float(recording.ts[-1]) + 0.1, 500)
    gyro = np.zeros((500, 3))
    gyro[100:200, 0] = 100.0        # mdeg/s-like values
    np.savez(path, t=np.asarray(recording.ts), omega=np.asarray(recording.omega)[:, :2],
             pixels=np.asarray(recording.pixels_nan()), image_size=np.array([780, 582]), gyro_t=gt, gyro=gyro)
    with pytest.raises(cj.CamobsInputError, match=r"the raw gyro stream: \|omega\| = 100 rad/s at sample 100 .*"
                                                  r"\(100 samples above 50 rad/s"):
        load_tracks(path)


# --- simulate judged against its truth ---------------------------------------------------


def _simulate(tmp_path, capsys, text):
    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    rc = main(["simulate", str(cfg), "--out", str(tmp_path / "run.npz")])
    return rc, capsys.readouterr().out, np.load(tmp_path / "run.npz")


OFF_TRUTH_RUNS = {
    # The weak example gains barely move fx in 2 s (500 -> ~490 px, truth 710).
    "example gains": (NOISE_OFF.replace("duration = 10.0", "duration = 2.0")
                      .replace('kind = "ekf"', 'kind = "fang2011"\ngains = "example"').replace("pixel_std = 0.316", ""),
                      "fx"),
    # Six frames: the EKF has seen almost nothing (fy ~590 px, truth 700).
    "six frames": (NOISE_OFF.replace("duration = 10.0", "duration = 0.16667"), "fy"),
}


@pytest.mark.parametrize("name", OFF_TRUTH_RUNS)
def test_simulate_far_from_the_truth_is_not_successful(tmp_path, capsys, name):
    """The estimator reports no failure, but the run ends off its truth: exit 1, and
    nothing printed says ``successful``."""
    text, worst = OFF_TRUTH_RUNS[name]
    rc, out, run = _simulate(tmp_path, capsys, text)
    assert rc == 1, out
    assert "successful" not in out, out
    assert "status: off_truth" in out and f"vs truth: NOT within 1 % of the truth: {worst} off by" in out, out
    assert str(run["status"]) == "off_truth" and str(run["result"]) == "successful"   # the estimator's own
    assert run["relative_error"].max() > 0.1


def test_simulate_within_the_truth_is_successful(tmp_path, capsys):
    rc, out, run = _simulate(tmp_path, capsys, NOISE_OFF.replace("duration = 10.0", "duration = 2.0"))
    assert rc == 0, out
    assert "vs truth: within 1 % of the truth" in out and out.splitlines()[-2] == "status: successful", out
    assert str(run["status"]) == "successful" and np.all(run["relative_error"] <= 0.01)
