"""Sweeps: spec validation, chunk plans, resume after SIGKILL, sharded and
multi-process runs equal to the single-device run, dataset, summary and plots.

The runs go through subprocesses (tests/_sweep_worker.py) that share a persistent
compilation cache, so the program is compiled once per device layout; they set
EQX_ON_ERROR=nan because equinox's default error callbacks make an executable
uncacheable (results are unchanged unless an error fires). To keep compilation
short the subprocess sweep uses a fixed scene and the paper's gains; the slow test
at the end covers random scenes and every value axis."""

import io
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
from camobs_jax._dataset import done_chunks, load_sweep
from camobs_jax._errors import CamobsInputError
from camobs_jax._sweep import _open_plan, _Progress, chunk_items, make_plan, parse_sweep

ROOT = pathlib.Path(__file__).resolve().parents[1]
WORKER = ROOT / "tests" / "_sweep_worker.py"

BASE = {
    "camera": {"fx": 710.0, "fy": 700.0, "u0": 390.0, "v0": 290.0},
    "motion": {"duration": 2.0},
    "scene": {"n_points": 4},
    "noise": {"kind": "gaussian", "std": 0.0},
    "observer": {"gains": "recommended"},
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
    assert len(plan["groups"]) == 2
    seen = np.concatenate([chunk_items(plan, c) for c in range(plan["n_chunks"])])
    np.testing.assert_array_equal(np.sort(seen), np.arange(spec.n_points * 3))
    for c in range(plan["n_chunks"]):   # a chunk never mixes compiled groups
        pts = chunk_items(plan, c) // 3
        assert len({spec.points["scene.n_points"][p] for p in pts}) == 1
        assert len(chunk_items(plan, c)) <= 4


@pytest.mark.parametrize(
    "change, match",
    [
        ({"sweep": {"trajectories": 2, "bogus": 1}}, "unknown key.*bogus"),
        ({"metrics": {"epsilon": 0.01, "setle": 2.0}}, "unknown key.*setle"),
        ({"axes": {"noise.std": [-0.1]}}, "noise.std.*>= 0"),
        ({"axes": {"observer.gain_scale": [0.0, 1.0]}}, "gain_scale.*> 0"),
        ({"axes": {"observer.rate": [1.0]}, "observer": {"gains": "paper"}}, "rate.*recommended"),
        ({"axes": {"observer.k_param[0]": [1e-8]}}, "diagonal"),
        ({"axes": {"noise.std": [0.1]}, "noise": {"kind": "off"}}, "noise.std.*kind"),
        ({"axes": {"scene.n_points": [3]}}, "scene.n_points.*= 3.*N >= 4"),
        ({"axes": {"observer.bogus": [1]}}, "observer.bogus.*unknown key"),
        ({"axes": {"scene.seed": [1]}, "scene": {"points": [[0, 0, 3], [0.2, 0, 3], [0, 0.2, 3], [0.2, 0.3, 4]]}},
         "scene.seed.*random scene"),
        ({"sweep": {"trajectories": 2, "mode": "random"}}, "samples"),
        ({"sweep": {"trajectories": 0}}, "trajectories"),
        ({"metrics": {"settle": 5.0}}, "settle.*shorter than the run"),
        ({"axes": {"noise.std": {"start": 0, "stop": 1}}}, "num"),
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


def test_resume_refuses_a_different_spec(tmp_path):
    a = parse_sweep(_doc(axes={"noise.std": [0.0, 0.1]}))
    b = parse_sweep(_doc(axes={"noise.std": [0.0, 0.2]}))
    plan = _open_plan(a, tmp_path, 2, None, overwrite=False)
    assert _open_plan(a, tmp_path, 3, None, overwrite=False)["chunk_size"] == plan["chunk_size"] == 2
    with pytest.raises(CamobsInputError, match="different sweep"):
        _open_plan(b, tmp_path, 2, None, overwrite=False)


def test_progress_bar_shows_counts_and_eta():
    s = io.StringIO()
    bar = _Progress(4, 1, True, stream=s)
    for _ in range(3):
        bar.update()
    out = s.getvalue()
    assert "1/4 chunks" in out and "4/4 chunks" in out and "elapsed" in out and "done" in out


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
    assert ds.dims == ref.dims and ds.coords == ref.coords
    assert set(ds.data) == set(ref.data)
    for k, a in ref.data.items():
        b = ds.data[k]
        assert a.shape == b.shape and a.dtype == b.dtype, k
        if a.dtype.kind == "f":
            # bit-for-bit is what we see; 1e-12 is what we promise
            np.testing.assert_allclose(b, a, rtol=1e-12, atol=0, equal_nan=True, err_msg=k)
        else:
            np.testing.assert_array_equal(b, a, err_msg=k)


def test_reference_dataset_is_complete_and_labelled(work):
    ref = work["ref"]
    assert ref.complete and ref.shape == (2, 2, 3)
    assert ref.coords["noise.std"] == [0.0, 0.5] and ref.coords["observer.gain_scale"] == [0.5, 2.0]
    assert ref["rms_error.fx"].shape == (2, 2, 3) and ref["final_error"].shape == (2, 2, 3, 4)
    assert np.all(ref["scene_ok"])
    # one fixed scene: noise-free trajectories repeat, noisy ones differ (fresh noise per trajectory)
    assert len(np.unique(ref["final_error.fx"][0, 0])) == 1
    assert len(np.unique(ref["final_error.fx"][1, 0])) == 3
    assert not np.array_equal(ref["final_error"][0, 0], ref["final_error"][0, 1])   # gain scale acts
    rows = ref.summary()
    assert len(rows) == 4 and rows[1]["noise.std"] == 0.0 and rows[1]["observer.gain_scale"] == 2.0
    conv = ref["converged"][0, 1] & ~ref["diverged"][0, 1]
    assert rows[1]["converged"] == pytest.approx(ref["converged"][0, 1].mean())
    if conv.any():
        assert rows[1]["t_conv_median_s"] == pytest.approx(np.median(ref["converge_time"][0, 1][ref["converged"][0, 1]]))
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
    stamps = {c: (out / "chunks" / f"c{c:06d}.npz").stat().st_mtime_ns for c in before}
    partial = load_sweep(out)
    assert not partial.complete and int(partial.done.sum()) == CHUNK * len(before)
    assert not (out / "dataset.npz").exists()

    r = _check(_sweep_cmd(work["spec"], out), env)      # resume: stored chunking, no --chunk-size
    assert f"{len(before)} already done" in r.stdout
    for c, ns in stamps.items():                        # done chunks were skipped, not redone
        assert (out / "chunks" / f"c{c:06d}.npz").stat().st_mtime_ns == ns
    _assert_same(load_sweep(out), work["ref"])


def test_four_devices_equal_one_device(work):
    out = work["dir"] / "four"
    _check(_sweep_cmd(work["spec"], out, "--chunk-size", "5"), _env(work["cache"], devices=4))
    with np.load(out / "chunks" / "c000000.npz") as z:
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
        with np.load(out / "chunks" / f"c{c:06d}.npz") as z:
            by_proc.add(int(z["process"]))
    assert by_proc == {0, 1}
    _assert_same(load_sweep(out), work["ref"])


def test_plots_of_a_sweep(work, tmp_path):
    from camobs_jax.plotting_sweep import plot_heatmap, plot_sweep

    ref = work["ref"]
    paths = plot_sweep(work["dir"] / "reference", tmp_path)
    names = {p.name for p in paths}
    assert {"vs_noise_std.png", "vs_observer_gain_scale.png", "convergence_time_hist.png",
            "heatmap_noise_std__observer_gain_scale.png"} <= names
    assert all(p.stat().st_size > 10_000 for p in paths)
    ax = plot_heatmap(ref, "rms_error.fx", "observer.gain_scale", "noise.std")
    cells = np.ma.filled(ax.images[0].get_array(), np.nan)
    for i in range(2):
        for j in range(2):
            v = ref["rms_error.fx"][i, j][~ref["diverged"][i, j]]
            expect = np.median(v) if v.size >= 3 else np.nan      # documented: >= 3 (and 10 %) runs left
            np.testing.assert_allclose(cells[i, j], expect, rtol=1e-12, equal_nan=True)
    ax = plot_heatmap(ref, "converged", "observer.gain_scale", "noise.std")
    cells = np.ma.filled(ax.images[0].get_array(), np.nan)
    for i in range(2):
        for j in range(2):
            expect = ref["converged"][i, j].mean()
            np.testing.assert_allclose(cells[i, j], expect, rtol=1e-12, equal_nan=True)


def _direct_run(doc, overrides, seed, point, traj, crn=False, scene_seed=None):
    """One sweep item recomputed through the config builders, without vmap."""
    import jax
    import jax.numpy as jnp

    import camobs_jax as cj
    from camobs_jax._config import build_estimator, build_measurements, build_scenario, parse_config
    from camobs_jax._metrics import MetricSpec, solution_metrics
    from camobs_jax._sweep import _set_dotted

    base = {k: v for k, v in doc.items() if k not in ("sweep", "metrics")}
    for k, v in overrides.items():
        base = _set_dotted(base, k, v)
    cfg = parse_config(base)
    kt = jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(seed), 0 if crn else point), traj)
    scene_key = jax.random.fold_in(kt, 0)
    if scene_seed is not None:   # a scene.seed axis: the scene depends on (seed value, r) only
        scene_key = jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(scene_seed), traj), 0)
    truth = cj.simulate_truth(build_scenario(cfg, key=scene_key))
    meas = build_measurements(cfg, truth, key=jax.random.fold_in(kt, 1))
    sol = cj.solve_observer(build_estimator(cfg, meas), meas, jnp.asarray(cfg.observer["initial"]))
    return solution_metrics(sol, truth, MetricSpec(**doc.get("metrics", {})))


def test_a_sweep_item_equals_a_direct_configured_run(work):
    """The vmapped item (noise.std = 0.5, gain_scale = 2, r = 1) against the config
    builders with the same keys: the sweep adds batching, not different physics."""
    ref = work["ref"]
    doc = ref.attrs["spec"]
    m = _direct_run(doc, {"noise.std": 0.5, "observer.gain_scale": 2.0}, seed=7, point=3, traj=1)
    np.testing.assert_allclose(np.asarray(m.final_error), ref["final_error"][1, 1, 1], rtol=1e-8)
    np.testing.assert_allclose(np.asarray(m.rms_error), ref["rms_error"][1, 1, 1], rtol=1e-8)
    assert bool(m.diverged) == bool(ref["diverged"][1, 1, 1])


@pytest.mark.slow
def test_every_value_axis_acts_like_the_config_key(tmp_path):
    """Random samples over all value axes at once; each item equals a direct run of
    the config with those keys set (k_param[0] edits the explicit diagonal)."""
    from camobs_jax._sweep import run_sweep

    doc = json.loads(json.dumps(BASE))
    doc["observer"] = {"k_param": [2e-8, 1e-3, 1e-3, 2e-8, 1e-3, 1e-3],
                       "initial": {"fx": 500.0, "fy": 510.0, "u0": 400.0, "v0": 300.0}}
    axes = {"observer.k": {"min": 10.0, "max": 30.0}, "observer.k_param[0]": {"min": 1e-8, "max": 4e-8},
            "observer.initial.fx": {"min": 480.0, "max": 520.0}, "camera.fx": {"min": 700.0, "max": 720.0},
            "motion.amplitude": {"min": 0.8, "max": 1.2}, "noise.gyro_std": [0.0, 0.001],
            "noise.std": {"min": 0.0, "max": 0.2}, "scene.seed": [3, 4],
            "observer.gain_scale": {"min": 0.5, "max": 2.0}}
    doc["sweep"] = {"trajectories": 1, "seed": 5, "mode": "random", "samples": 3, "axes": axes}
    doc["metrics"] = {"settle": 1.0}
    spec = parse_sweep(doc)
    ds = run_sweep(spec, tmp_path / "all", progress=False).dataset
    for p in range(3):
        v = {a: spec.points[a][p] for a in spec.axes}
        kp = list(doc["observer"]["k_param"])
        kp[0] = v.pop("observer.k_param[0]")
        fx0 = v.pop("observer.initial.fx")
        over = dict(v, **{"observer.k_param": kp, "observer.initial": dict(doc["observer"]["initial"], fx=fx0)})
        scene_seed = over.pop("scene.seed")
        m = _direct_run(doc, over, seed=5, point=p, traj=0, scene_seed=scene_seed)
        np.testing.assert_allclose(np.asarray(m.final_error), ds["final_error"][p, 0], rtol=1e-8)
        np.testing.assert_allclose(np.asarray(m.rms_error), ds["rms_error"][p, 0], rtol=1e-8)
