"""Sweeps: spec validation, chunk plans, resume after SIGKILL, sharded and
multi-process runs equal to the single-device run, dataset, summary and plots.

The runs go through subprocesses (tests/_sweep_worker.py) that share a persistent
compilation cache, so the program is compiled once per device layout; they set
EQX_ON_ERROR=nan because equinox's default error callbacks make an executable
uncacheable (results are unchanged unless an error fires). To keep compilation
short the subprocess sweep uses a fixed scene and the paper's gains; the slow test
at the end covers random scenes and every value axis."""

import dataclasses
import json
import os
import pathlib
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

import camobs_jax  # noqa: F401  (float64)
from camobs_jax import sweeps
from camobs_jax._config import parse_config
from camobs_jax._errors import CamobsInputError
from camobs_jax._options import value_paths
from camobs_jax._run import run_config
from camobs_jax.sweeps import chunk_items, load_sweep, make_plan, parse_sweep
from camobs_jax.sweeps._dataset import chunk_path, done_chunks
from camobs_jax.sweeps._driver import _open_plan
from camobs_jax.sweeps._spec import set_dotted
from camobs_jax.sweeps._trajectory import trajectory_keys

ROOT = pathlib.Path(__file__).resolve().parents[1]
WORKER = ROOT / "tests" / "_sweep_worker.py"

BASE = {
    "camera": {"fx": 710.0, "fy": 700.0, "u0": 390.0, "v0": 290.0},
    "motion": {"duration": 2.0},
    "scene": {"n_points": 4},
    "noise": {"kind": "gaussian", "std": 0.0},
    "observer": {"gains": "gramian"},
}
SPEC_TOML = """
[camera]
fx = 710.0
fy = 700.0
u0 = 390.0
v0 = 290.0
[motion]
duration = 2.0
[scene]
points = [[-0.3, 0.2, 3.0], [0.4, -0.1, 2.5], [0.1, 0.35, 4.0], [-0.2, -0.3, 3.5]]
[noise]
kind = "gaussian"
std = 0.0
[observer]
gains = "paper"
[sweep]
trajectories = 3
seed = 7
[sweep.axes]
"noise.std" = [0.0, 0.5]
"observer.gain_scale" = [0.5, 2.0]
[metrics]
epsilon = 0.05
settle = 1.0
"""
N_ITEMS = 12
CHUNK = 2          # 6 chunks


def _doc(**sweep):
    d = json.loads(json.dumps(BASE))
    d["sweep"] = {"trajectories": 2, **sweep}
    d["metrics"] = {"settle": 1.0}
    return d


# --- spec and plan (no compilation) ---

def test_grid_spec_points_and_coordinates():
    spec = parse_sweep(_doc(axes={"noise.std": [0.0, 0.3, 1.0],
                                  "observer.gain_scale": {"start": 0.1, "stop": 10.0, "num": 3, "log": True}}))
    assert spec.point_shape == (3, 3) and spec.n_points == 9
    assert spec.dims == ("noise.std", "observer.gain_scale", "trajectory")
    np.testing.assert_allclose(spec.coords()["observer.gain_scale"], [0.1, 1.0, 10.0])
    # C order: the last axis varies fastest
    assert spec.points["noise.std"][:4] == [0.0, 0.0, 0.0, 0.3]
    assert spec.points["observer.gain_scale"][:4] == pytest.approx([0.1, 1.0, 10.0, 0.1])


def test_random_spec_is_reproducible_and_in_range():
    axes = {"noise.std": {"min": 0.1, "max": 1.0, "log": True}, "scene.n_points": [4, 6]}
    a = parse_sweep(_doc(mode="random", samples=50, seed=3, axes=axes))
    b = parse_sweep(_doc(mode="random", samples=50, seed=3, axes=axes))
    c = parse_sweep(_doc(mode="random", samples=50, seed=4, axes=axes))
    assert a.points == b.points and a.points != c.points
    s = np.asarray(a.points["noise.std"])
    assert a.point_shape == (50,) and np.all((s >= 0.1) & (s <= 1.0))
    assert set(a.points["scene.n_points"]) == {4, 6}
    assert a.dims == ("sample", "trajectory")


def test_plan_covers_every_item_once_and_groups_static_axes():
    spec = parse_sweep(_doc(trajectories=3, axes={"scene.n_points": [4, 5], "noise.std": [0.0, 0.2, 0.4]}))
    assert spec.static_axes == ("scene.n_points",) and spec.value_axes == ("noise.std",)
    plan = make_plan(spec, chunk_size=4)
    assert len(plan.groups) == 2
    seen = np.concatenate([chunk_items(plan, c) for c in range(plan.n_chunks)])
    np.testing.assert_array_equal(np.sort(seen), np.arange(spec.n_points * 3))
    for c in range(plan.n_chunks):   # a chunk never mixes compiled groups
        pts = chunk_items(plan, c) // 3
        assert len({spec.points["scene.n_points"][p] for p in pts}) == 1
        assert len(chunk_items(plan, c)) <= 4


@pytest.mark.parametrize(
    "change, match",
    [
        ({"sweep": {"trajectories": 2, "bogus": 1}}, "bogus: unknown key"),
        ({"metrics": {"epsilon": 0.01, "setle": 2.0}}, "setle: unknown key"),
        ({"axes": {"noise.std": [-0.1]}}, "noise.std.*>= 0"),
        ({"axes": {"observer.gain_scale": [0.0, 1.0]}}, "gain_scale.*> 0"),
        ({"axes": {"observer.rate": [1.0]}, "observer": {"gains": "paper"}}, "observer.rate.*not a key of gains = 'example'"),
        ({"axes": {"observer.k_param[0]": [1e-8]}}, r"no k_param\[0\]"),
        ({"axes": {"noise.std": [0.1]}, "noise": {"kind": "off"}}, "noise.std.*unknown key for 'off'"),
        ({"axes": {"scene.n_points": [3]}}, "scene.n_points.*= 3.*must be >= 4.*N >= 4"),
        ({"axes": {"observer.bogus": [1]}}, "observer.bogus.*unknown key"),
        ({"axes": {"scene.seed": [1]}, "scene": {"points": [[0, 0, 3], [0.2, 0, 3], [0, 0.2, 3], [0.2, 0.3, 4]]}},
         "scene.seed.*unknown key for 'points'"),
        ({"sweep": {"trajectories": 2, "mode": "random"}}, "samples"),
        ({"sweep": {"trajectories": 0}}, "trajectories"),
        ({"metrics": {"settle": 5.0}}, "settle.*shorter than the run"),
        ({"axes": {"noise.std": {"start": 0, "stop": 1}}}, "num"),
        # the typed [sweep] and [metrics] tables (sweeps/_tables.py): bounds, choices, types, cross-field rules
        ({"sweep": {"trajectories": 2, "mode": "gird"}}, r"\[sweep\] mode: must be one of 'grid', 'random', got "
                                                         r"'gird' \(did you mean 'grid'\?\)"),
        ({"sweep": {"trajectories": 2, "samples": 3}}, r"\[sweep\] samples: only applies to mode = 'random'"),
        ({"sweep": {"trajectories": 2, "chunk_size": 0}}, r"\[sweep\] chunk_size: must be >= 1, got 0"),
        ({"sweep": {"trajectories": 1.5}}, r"\[sweep\] trajectories: must be an integer, got 1.5"),
        ({"sweep": {"trajectories": 2, "save_trajectories": 1}}, r"save_trajectories: must be true or false, got 1"),
        ({"sweep": {"seed": 1}}, r"\[sweep\] is missing required key 'trajectories'"),
        ({"axes": [1]}, r"\[sweep.axes\] must be a table"),
        ({"sweep": {"trajectories": 2, "bogus": 1, "sed": 2}}, r"bogus, sed: unknown keys \(allowed: axes, "),
        ({"metrics": {"epsilon": 0.0}}, r"\[metrics\] epsilon: must be > 0, got 0"),
        ({"metrics": {"hold": -1.0}}, r"\[metrics\] hold: must be >= 0 s, got -1"),
        ({"metrics": {"epsilon": 0.1, "diverge": 0.05}}, r"\[metrics\] diverge \(0.05\) must exceed epsilon \(0.1\)"),
        ({"metrics": {"diverge": "big"}}, r"\[metrics\] diverge: must be a number, got 'big'"),
        ({"metrics": 3}, r"\[metrics\] must be a table"),
    ],
)
def test_bad_specs_name_the_problem(change, match):
    doc = _doc(axes={"noise.std": [0.0]})
    for k, v in change.items():
        if k == "axes":
            doc["sweep"]["axes"] = v
        elif k == "sweep":
            doc["sweep"] = dict(v, axes=doc["sweep"].get("axes", {}))
        else:
            doc[k] = v
    with pytest.raises(CamobsInputError, match=match):
        parse_sweep(doc)


def test_sweep_tables_are_typed_and_in_the_reference():
    """[sweep] and [metrics] parse into typed tables whose declarations give the defaults
    and the reference rows; [metrics] takes MetricSpec's declared keys and defaults."""
    from camobs_jax._metrics import MetricSpec
    from camobs_jax.sweeps._tables import MetricsOptions, SweepOptions, parse_metrics_table, sweep_reference

    spec = parse_sweep(_doc(axes={"noise.std": [0.0]}))
    assert (spec.mode, spec.seed, spec.chunk_size, spec.save_trajectories) == ("grid", 0, None, False)
    assert spec.metrics == MetricSpec(settle=1.0)
    assert [f.name for f in dataclasses.fields(MetricsOptions)] == [f.name for f in dataclasses.fields(MetricSpec)]
    assert parse_metrics_table({}) == MetricSpec()
    rows = sweep_reference()
    keys = [("sweep", f.name) for f in dataclasses.fields(SweepOptions)] + [("metrics", k) for k in
                                                                             ("epsilon", "settle", "diverge", "hold")]
    assert [tuple(c.strip().strip("`[]") for c in r.split("|")[1:3]) for r in rows] == keys
    assert "| required |" in rows[0] and '| `"grid"` |' in rows[2] and "| 0.5 |" in rows[-2]


def test_the_plan_is_a_frozen_type_that_round_trips_and_refuses_other_versions(tmp_path):
    """The plan has named fields (no dict read by position), is frozen, survives its JSON
    round trip with its plan id, and a plan of another version or shape is refused by name."""
    from camobs_jax.sweeps._plan import PLAN_VERSION, SweepPlan

    spec = parse_sweep(_doc(trajectories=3, axes={"scene.n_points": [4, 5], "noise.std": [0.0, 0.2]}))
    plan = make_plan(spec, chunk_size=4)
    assert plan.chunks[0].group == 0 and plan.groups[1].static == {"scene.n_points": 5}
    with pytest.raises(dataclasses.FrozenInstanceError):
        plan.chunk_size = 8
    doc = json.loads(json.dumps(plan.to_json()))
    back = SweepPlan.from_json(doc, "sweep.json")
    assert back == plan and back.plan_id == plan.plan_id == plan.digest()
    assert make_plan(spec, chunk_size=3).plan_id != plan.plan_id      # the chunking is part of it
    with pytest.raises(CamobsInputError, match=f"sweep.json holds a sweep plan of version 1, and this camobs-jax "
                                               f"reads version {PLAN_VERSION}: run the sweep again with overwrite=True"):
        SweepPlan.from_json(dict(doc, version=1), "sweep.json")
    with pytest.raises(CamobsInputError, match="sweep.json is not a sweep plan \\(no 'fields'\\)"):
        SweepPlan.from_json({k: v for k, v in doc.items() if k != "fields"}, "sweep.json")


def test_resume_refuses_a_different_spec(tmp_path):
    a = parse_sweep(_doc(axes={"noise.std": [0.0, 0.1]}))
    b = parse_sweep(_doc(axes={"noise.std": [0.0, 0.2]}))
    plan = _open_plan(a, tmp_path, 2, None, overwrite=False)
    assert _open_plan(a, tmp_path, 3, None, overwrite=False).chunk_size == plan.chunk_size == 2
    with pytest.raises(CamobsInputError, match="different sweep"):
        _open_plan(b, tmp_path, 2, None, overwrite=False)


# --- real runs in subprocesses ---

def _env(cache, devices=None):
    env = dict(os.environ)
    env.update(EQX_ON_ERROR="nan", JAX_PLATFORMS="cpu", JAX_COMPILATION_CACHE_DIR=str(cache),
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0", PYTHONPATH=str(ROOT))
    env.pop("XLA_FLAGS", None)
    if devices:
        env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={devices}"
    return env


def _sweep_cmd(spec, out, *extra, delay=None):
    pre = ["--delay", str(delay)] if delay else []
    return [sys.executable, str(WORKER), *pre, "sweep", str(spec), "--out", str(out), "--no-progress", *extra]


def _check(proc_or_args, env, timeout=300):
    r = subprocess.run(proc_or_args, env=env, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, f"worker failed ({r.returncode}):\n{r.stdout}\n{r.stderr[-3000:]}"
    return r


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    d = tmp_path_factory.mktemp("sweep")
    spec = d / "spec.toml"
    spec.write_text(SPEC_TOML)
    cache = d / "jax_cache"
    _check(_sweep_cmd(spec, d / "reference", "--chunk-size", str(CHUNK)), _env(cache))
    return {"dir": d, "spec": spec, "cache": cache, "ref": load_sweep(d / "reference")}


def _assert_same(ds, ref):
    assert dict(ds.sizes) == dict(ref.sizes) and set(ds.coords) == set(ref.coords)
    for c in ref.coords:
        np.testing.assert_array_equal(ds[c].values, ref[c].values, err_msg=c)
    assert set(ds.data_vars) == set(ref.data_vars)
    for k in ref.data_vars:
        a, b = ref[k].values, ds[k].values
        assert ds[k].dims == ref[k].dims and a.shape == b.shape and a.dtype == b.dtype, k
        if a.dtype.kind == "f":
            # bit-for-bit is what we see; 1e-12 is what we promise
            np.testing.assert_allclose(b, a, rtol=1e-12, atol=0, equal_nan=True, err_msg=k)
        else:
            np.testing.assert_array_equal(b, a, err_msg=k)


def test_reference_dataset_is_complete_and_labelled(work):
    ref = work["ref"]
    assert ref.attrs["complete"] and ref["done"].shape == (2, 2, 3)
    assert ref["done"].dims == ("noise.std", "observer.gain_scale", "trajectory")
    assert ref["noise.std"].values.tolist() == [0.0, 0.5] and ref["observer.gain_scale"].values.tolist() == [0.5, 2.0]
    assert ref["final_error"].dims[-1] == "intrinsic" and ref["intrinsic"].values.tolist() == ["fx", "fy", "u0", "v0"]
    fx = ref["final_error"].sel(intrinsic="fx").values
    assert ref["rms_error"].sel(intrinsic="fx").shape == (2, 2, 3) and ref["final_error"].shape == (2, 2, 3, 4)
    assert np.all(ref["scene_ok"])
    # one fixed scene: noise-free trajectories repeat, noisy ones differ (fresh noise per trajectory)
    assert len(np.unique(fx[0, 0])) == 1
    assert len(np.unique(fx[1, 0])) == 3
    assert not np.array_equal(ref["final_error"].values[0, 0], ref["final_error"].values[0, 1])   # gain scale acts
    sel = ref.sel({"noise.std": 0.0, "observer.gain_scale": 2.0})
    np.testing.assert_array_equal(sel["final_error"].values, ref["final_error"].values[0, 1])
    rows = sweeps.summary(ref)
    assert len(rows) == 4 and rows[1]["noise.std"] == 0.0 and rows[1]["observer.gain_scale"] == 2.0
    conv = ref["converged"].values[0, 1]
    assert rows[1]["converged"] == pytest.approx(conv.mean())
    if conv.any():
        assert rows[1]["t_conv_median_s"] == pytest.approx(np.median(ref["converge_time"].values[0, 1][conv]))
    csv = (work["dir"] / "reference" / "summary.csv").read_text().splitlines()
    assert len(csv) == 5 and csv[0].startswith("noise.std,observer.gain_scale,n,")


def test_sigkill_then_resume_equals_uninterrupted_run(work):
    out = work["dir"] / "killed"
    env = _env(work["cache"])
    p = subprocess.Popen(_sweep_cmd(work["spec"], out, "--chunk-size", str(CHUNK), delay=0.8), env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    try:
        while len(done_chunks(out)) < 2:
            assert p.poll() is None, f"worker ended before it was killed:\n{p.communicate()[1][-3000:]}"
            assert time.monotonic() - t0 < 240, "no chunk written within 240 s"
            time.sleep(0.05)
        p.send_signal(signal.SIGKILL)
    finally:
        p.kill()
        p.communicate()
    assert p.returncode == -signal.SIGKILL
    before = sorted(done_chunks(out))
    assert 2 <= len(before) < N_ITEMS // CHUNK
    stamps = {c: chunk_path(out, c).stat().st_mtime_ns for c in before}
    partial = load_sweep(out)
    assert not partial.attrs["complete"] and int(partial["done"].sum()) == CHUNK * len(before)
    assert not (out / "dataset.npz").exists()

    r = _check(_sweep_cmd(work["spec"], out), env)      # resume: stored chunking, no --chunk-size
    assert f"{len(before)} already done" in r.stdout
    for c, ns in stamps.items():                        # done chunks were skipped, not redone
        assert chunk_path(out, c).stat().st_mtime_ns == ns
    _assert_same(load_sweep(out), work["ref"])


def test_damaged_chunk_is_named_and_recomputed(work):
    """A chunk file truncated after it was written (its checksum no longer matches)
    is named on the next run and recomputed; the dataset equals the reference."""
    out = work["dir"] / "damaged"
    env = _env(work["cache"])
    _check(_sweep_cmd(work["spec"], out, "--chunk-size", str(CHUNK)), env)
    victim = chunk_path(out, 1)
    victim.write_bytes(victim.read_bytes()[:200])       # truncated: no longer a valid NPZ
    other = chunk_path(out, 3)
    raw = bytearray(other.read_bytes())
    raw[-30] ^= 0xFF                                    # one flipped byte: the checksum catches it
    other.write_bytes(bytes(raw))
    (out / "dataset.npz").unlink()
    assert done_chunks(out) == set(range(N_ITEMS // CHUNK)) - {1, 3}
    r = _check(_sweep_cmd(work["spec"], out), env)
    assert "chunk 1" in r.stderr and "chunk 3" in r.stderr and "damaged" in r.stderr
    assert f"{N_ITEMS // CHUNK - 2} already done" in r.stdout
    _assert_same(load_sweep(out), work["ref"])


def test_progress_bar_and_errors_before_compute(work, tmp_path):
    r = _check(_sweep_cmd(work["spec"], tmp_path / "bar", "--chunk-size", str(CHUNK))[:-1] if False else
               [sys.executable, str(WORKER), "sweep", str(work["spec"]), "--out", str(tmp_path / "bar")],
               _env(work["cache"]))
    assert "traj" in r.stderr and "100%" in r.stderr and f"{N_ITEMS}/{N_ITEMS}" in r.stderr
    (tmp_path / "file").write_text("x")
    bad = subprocess.run([sys.executable, str(WORKER), "sweep", str(work["spec"]), "--out", str(tmp_path / "file")],
                         env=_env(work["cache"]), capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "is not a folder" in bad.stderr


def test_four_devices_equal_one_device(work):
    out = work["dir"] / "four"
    _check(_sweep_cmd(work["spec"], out, "--chunk-size", "5"), _env(work["cache"], devices=4))
    with np.load(chunk_path(out, 0)) as z:
        assert int(z["n_devices"]) == 4
    _assert_same(load_sweep(out), work["ref"])


def test_two_processes_equal_one_process(work):
    out = work["dir"] / "two"
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = _env(work["cache"])
    # Both are always started: a process whose peer never comes aborts with SIGABRT.
    procs = [subprocess.Popen(_sweep_cmd(work["spec"], out, "--chunk-size", str(CHUNK),
                                         "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2",
                                         "--process-id", str(i), "--init-timeout", "120"),
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for i in range(2)]
    logs = []
    try:
        for p in procs:
            logs.append(p.communicate(timeout=300))
    finally:
        for p in procs:
            p.kill()
    for p, (o, e) in zip(procs, logs):
        assert p.returncode == 0, f"process failed ({p.returncode}):\n{o}\n{e[-3000:]}"
    by_proc = set()
    for c in done_chunks(out):
        with np.load(chunk_path(out, c)) as z:
            by_proc.add(int(z["process"]))
    assert by_proc == {0, 1}
    _assert_same(load_sweep(out), work["ref"])


def test_plots_of_a_sweep(work, tmp_path):
    from camobs_jax.plotting import plot_heatmap, plot_sweep
    from camobs_jax.sweeps import select

    ref = work["ref"]
    paths = plot_sweep(ref, tmp_path, name="reference")
    names = {p.name for p in paths}
    assert {"vs_noise_std.png", "vs_observer_gain_scale.png", "convergence_time_hist.png",
            "heatmap_noise_std__observer_gain_scale.png"} <= names
    assert all(p.stat().st_size > 10_000 for p in paths)
    rms = ref["rms_error"].sel(intrinsic="fx").values
    div = ref["failed"].values
    ax = plot_heatmap(ref, "rms_error.fx", "observer.gain_scale", "noise.std")
    cells = np.ma.filled(ax.images[0].get_array(), np.nan)
    for i in range(2):
        for j in range(2):
            v = rms[i, j][~div[i, j]]
            expect = np.median(v) if v.size >= 3 else np.nan      # documented: >= 3 (and 10 %) runs left
            np.testing.assert_allclose(cells[i, j], expect, rtol=1e-12, equal_nan=True)
    ax = plot_heatmap(ref, "converged", "observer.gain_scale", "noise.std")
    cells = np.ma.filled(ax.images[0].get_array(), np.nan)
    for i in range(2):
        for j in range(2):
            np.testing.assert_allclose(cells[i, j], ref["converged"].values[i, j].mean(), rtol=1e-12)
    sel = plot_sweep(select(ref, {"noise.std": 0.5}), tmp_path / "sel")
    assert {p.name for p in sel} >= {"vs_observer_gain_scale.png", "convergence_time_hist.png"}


def test_plot_command_selects_and_names_pooled_axes(work, tmp_path, capsys):
    from camobs_jax.cli import main

    assert main(["plot", str(work["dir"] / "reference"), "--select", "noise.std=0.5", "--out", str(tmp_path)]) == 0
    assert "vs_observer_gain_scale.png" in capsys.readouterr().out
    assert main(["plot", str(work["dir"] / "reference"), "--select", "noise.std=0.7", "--out", str(tmp_path)]) == 2
    assert "not in the sweep" in capsys.readouterr().err
    # nothing converged in this 2 s noise-free sweep of the weak example gains: the figures still draw
    ref = work["ref"]
    assert not ref["converged"].values.any()
    from camobs_jax.plotting import plot_metric_vs_axis

    ax = plot_metric_vs_axis(ref, "converge_time", "noise.std")
    lo, hi = ax.get_ylim()
    assert lo == 0.0 and hi == pytest.approx(1.05 * 2.0) and ax.get_xlabel() == "pixel noise σ (px)"


# --- a sweep item is run_config of the config with the item's values ---

def _item_reference(doc, spec, values, point, traj):
    """The item through the TOML path: set each value in the config document, parse,
    and run_config with the item's keys (no traced overrides, no vmap)."""
    base = {k: v for k, v in doc.items() if k not in ("sweep", "metrics")}
    for k, v in values.items():
        if k not in ("scene.seed", "noise.seed"):
            base = set_dotted(base, k, v)
    cfg = parse_config(base)
    keys = trajectory_keys(spec, values, point, traj)
    return run_config(cfg, keys=keys, check=False).metrics(spec.metrics)


def test_a_sweep_item_equals_run_config(work):
    """The vmapped item (noise.std = 0.5, gain_scale = 2, r = 1) against run_config:
    the sweep adds batching, not different physics."""
    ref = work["ref"]
    doc = ref.attrs["spec"]
    spec = parse_sweep(doc)
    m = _item_reference(doc, spec, {"noise.std": 0.5, "observer.gain_scale": 2.0}, point=3, traj=1)
    for name in ("final_error", "rms_error", "converge_time", "output_rms", "max_rel_error"):
        np.testing.assert_allclose(np.asarray(getattr(m, name)), ref[name].values[1, 1, 1], rtol=1e-12, err_msg=name)
    assert bool(m.failed) == bool(ref["failed"].values[1, 1, 1])


_RANDOM = {"camera": {"fx": 710.0, "fy": 700.0, "u0": 390.0, "v0": 290.0}, "motion": {"duration": 1.5},
           "scene": {"n_points": 4}, "noise": {"kind": "gaussian", "std": 0.1, "gyro_std": 1e-3},
           "observer": {"gains": "gramian"}}
_EXPLICIT = {"camera": {"fx": 710.0, "fy": 700.0, "u0": 390.0, "v0": 290.0,
                        "ramp": {"start": 0.5, "stop": 1.0, "rate": [6.0, 6.0, 6.0, 6.0]}},
             "motion": {"profile": "samples", "duration": 1.5, "t": [0.0, 0.7, 1.5],
                        "omega": [[0.05, 0.1], [-0.05, 0.08], [0.02, -0.1]]}, "scene": {"points": [list(p) for p in camobs_jax._paper.POINTS]},
             "noise": {"kind": "paper"}, "observer": {"k_param": [2e-8, 1e-3, 1e-3, 2e-8, 1e-3, 1e-3],
                                                      "k_output": [20.0] * 6}}
_LS = {"camera": {"fx": 710.0, "fy": 700.0, "u0": 390.0, "v0": 290.0}, "motion": {"duration": 1.5},
       "scene": {"points": [list(p) for p in camobs_jax._paper.POINTS]}, "noise": {"kind": "step", "time": 1.0, "std": 0.3},
       "observer": {"kind": "filtered-ls"}}
_TUNED = {"camera": {"fx": 710.0, "fy": 700.0, "u0": 390.0, "v0": 290.0},
          "motion": {"profile": "multisine", "duration": 1.5, "amplitude": [[0.07, 0.02], [0.1, 0.03]],
                     "frequency": [[0.13, 0.4], [0.25, 0.5]]},
          "scene": {"points": [list(p) for p in camobs_jax._paper.POINTS]}, "noise": {"kind": "off"},
          "observer": {"gains": "tuned-diagonal"}}
_EKF = {"camera": {"fx": 710.0, "fy": 700.0, "u0": 390.0, "v0": 290.0}, "motion": {"duration": 1.5},
        "scene": {"points": [list(p) for p in camobs_jax._paper.POINTS]},
        "noise": {"kind": "gaussian", "std": 0.3, "gyro_std": 2e-3},
        "observer": {"kind": "ekf", "gyro_std": 2e-3, "estimate_bias": True, "bias_walk": 1e-3,
                     "intrinsics_walk": [0.5, 0.5, 0.5, 0.5],
                     "intrinsics_prior_std": [200.0, 200.0, 50.0, 50.0]}}
BASES = {"random": _RANDOM, "explicit": _EXPLICIT, "filtered-ls": _LS, "tuned": _TUNED, "ekf": _EKF}


def _axis_cases():
    """(base, axis) for every traceable key of every base config; each key appears once."""
    seen, cases = set(), []
    for name, doc in BASES.items():
        for axis in value_paths(parse_config(doc)):
            if axis not in seen:
                seen.add(axis)
                cases.append((name, axis))
    return cases


def _perturb(meta, axis, value):
    """A second value for ``axis`` (same shape, inside its bounds)."""
    if meta.get("integer"):
        return int(value) + 3
    a = np.asarray(value, float)
    new = a * 1.07 + (0.02 if meta.get("lo") is None else 0.0)
    if meta.get("hi") is not None:
        new = np.minimum(new, meta["hi"] * 0.999)
    if meta.get("lo") is not None and not np.all(a > 0):
        new = a + 0.01
    if np.array_equal(new, a):   # at the upper bound already (e.g. a probability of 0.999): go down
        new = a * 0.95
    return new.tolist() if new.ndim else float(new)


@pytest.fixture(scope="module")
def value_axis_sweeps():
    """One random-mode sweep per base config over all its traceable keys at once
    (2 samples, 1 trajectory): each compiled once, checked per axis below."""
    out = {}
    cases = _axis_cases()
    for name, doc in BASES.items():
        cfg = parse_config(doc)
        paths = value_paths(cfg)
        axes = {}
        for base_name, axis in cases:
            if base_name != name:
                continue
            meta = paths[axis]
            current = _current(cfg, axis)
            axes[axis] = [_to_toml(current), _perturb(meta, axis, current)]
        spec_doc = dict(doc, sweep={"trajectories": 1, "seed": 11, "mode": "random", "samples": 2, "axes": axes},
                        metrics={"settle": 0.5})
        spec = parse_sweep(spec_doc)   # validates every value; then sample p takes the p-th value of every axis
        spec = dataclasses.replace(spec, points={a: [axes[a][0], axes[a][1]] for a in spec.axes})
        run = sweeps.run_sweep(spec, pathlib.Path(f"/tmp/camobs_axes_{os.getpid()}_{name}"), progress=False,
                               overwrite=True)
        out[name] = (spec_doc, spec, run.dataset)
    return out


def _current(cfg, axis):
    from camobs_jax._options import field_of

    return field_of(cfg, axis)[1]


def _to_toml(v):
    a = np.asarray(v)
    return a.tolist() if a.ndim else (int(a) if a.dtype.kind in "iu" else float(a))


@pytest.mark.parametrize("base,axis", _axis_cases(), ids=[f"{b}:{a}" for b, a in _axis_cases()])
def test_every_value_axis_equals_run_config(value_axis_sweeps, base, axis):
    """For each traceable key: sweep item p (all that base's keys at sample p's values)
    equals run_config of the config with those values set through the TOML path, to
    1e-12 — and the key acts (changing only it changes the run)."""
    spec_doc, spec, ds = value_axis_sweeps[base]
    for p in range(2):
        values = {a: spec.points[a][p] for a in spec.axes}
        m = _item_reference(spec_doc, spec, values, point=p, traj=0)
        for name in ("final_error", "rms_error", "output_rms", "max_rel_error"):
            np.testing.assert_allclose(np.asarray(getattr(m, name)), ds[name].values[p, 0], rtol=1e-12, atol=1e-9,
                                       err_msg=f"{axis} sample {p}: {name}")
    # the key acts: change it alone (its own elements, or the whole array it is an element of, left out)
    related = {a for a in spec.axes if a != axis and (a.startswith(axis + "[") or axis.startswith(a + "["))}
    values = {a: spec.points[a][0] for a in spec.axes if a not in related}
    changed = dict(values, **{axis: spec.points[axis][1]})
    assert spec.points[axis][0] != spec.points[axis][1]
    m0 = _item_reference(spec_doc, spec, values, point=0, traj=0)
    m1 = _item_reference(spec_doc, spec, changed, point=0, traj=0)
    assert not np.allclose(np.asarray(m0.final_error), np.asarray(m1.final_error), rtol=1e-13, atol=0), \
        f"{axis} does not change the run"


def test_a_check_that_cannot_run_under_tracing_sets_a_status():
    """A non-SPD Λ reached through a traced value (here a negative k_param element, put
    in past the spec's own validation) is not run silently: the trajectory's status is
    ``invalid_input`` and the summary counts it."""
    import jax
    import xarray as xr

    from camobs_jax._metrics import STATUS_NAMES
    from camobs_jax.sweeps._trajectory import trajectory_fn

    doc = dict(_EXPLICIT, sweep={"trajectories": 1, "axes": {"observer.k_param[1]": [1e-3]}}, metrics={"settle": 0.5})
    spec = parse_sweep(doc)
    fn = jax.jit(jax.vmap(trajectory_fn(spec.group_config({}), spec)))
    out = fn({"observer.k_param[1]": np.array([1e-3, -1e-3])}, np.zeros(2, np.uint32), np.zeros(2, np.uint32))
    names = [STATUS_NAMES[int(c)] for c in out["status"]]
    assert names[0] != "invalid_input" and names[1] == "invalid_input" and bool(out["failed"][1])
    ds = xr.Dataset({k: (("sample", "trajectory") + ("intrinsic",) * (np.ndim(v) - 1), np.asarray(v)[:, None])
                     for k, v in out.items()} | {"done": (("sample", "trajectory"), np.ones((2, 1), bool))},
                    attrs={"axes": [], "mode": "random", "status_names": list(STATUS_NAMES)})
    rows = sweeps.summary(ds)
    assert [r["status_counts"] for r in rows] == [{names[0]: 1}, {"invalid_input": 1}]
    assert [r["failed"] for r in rows] == [float(out["failed"][0]), 1.0]
