"""One pipeline for a configured run: config -> scenario -> truth -> measurements ->
estimator -> solution -> metrics.

Each step has one builder. The builders read every value from the config with JAX
operations, so any traceable key may carry a traced value (a sweep replaces keys
with :func:`camobs_jax._options.with_values` and vmaps): :func:`simulate_run` is the
one function behind both ``run_config`` (``camobs-jax simulate``) and every sweep
trajectory."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._config import RunConfig
from ._diffrax_driver import ObserverSolution, solve_observer
from ._errors import CamobsInputError
from ._measurements import LowPassFilter, measure
from ._metrics import METRIC_FIELDS, MetricSpec, TrajectoryMetrics, solution_metrics
from ._motion import ConstantIntrinsics, RampIntrinsics, ZoomIntrinsics
from ._recording import Recording
from ._results import RESULTS
from ._simulate import Scenario, Truth, check_scenario, simulate_truth


def build_omega(cfg: RunConfig):
    """ω(t) of ``[motion]`` (eq 27, a multisine, or samples)."""
    return cfg.motion.build()


def build_intrinsics_schedule(cfg: RunConfig):
    """The true [fx, fy, u0, v0](t): constant, the eq 29 ramp of ``[camera.ramp]``, or
    the zoom of ``[camera.zoom]``."""
    cam = cfg.camera
    k = cam.intrinsics()
    if cam.zoom is not None:
        return ZoomIntrinsics(k, cam.zoom.times, cam.zoom.fx, cam.zoom.transition)
    if cam.ramp is None:
        return ConstantIntrinsics(k)
    return RampIntrinsics(k, jnp.asarray(cam.ramp.rate, float), cam.ramp.start, cam.ramp.stop)


def _lens(cfg: RunConfig) -> dict:
    """The scenario's lens and shutter from ``[camera]`` (none: the paper's pinhole)."""
    from ._camera import DISTORTION_MODELS

    cam = cfg.camera
    out = {}
    if cam.distortion != "none":
        out.update(lens=DISTORTION_MODELS[cam.distortion], distortion=jnp.asarray(cam.distortion_k, float))
    if not (isinstance(cam.readout, (int, float)) and cam.readout == 0):
        out["readout"] = cam.readout
    return out


def build_scenario(cfg: RunConfig, scene_key, points=None) -> tuple[Scenario, jax.Array]:
    """The scenario and whether its scene is valid (always, for explicit points; for a
    random scene, whether one satisfying Assumption 1 and staying in view was found).

    ``points`` (N, 3), camera-frame points at t = 0 (m), replaces ``[scene]``: an array
    argument, so that runs on different scenes (traced, vmapped) share one program."""
    omega, sched = build_omega(cfg), build_intrinsics_schedule(cfg)
    scenario = Scenario(sched, omega, jnp.zeros((cfg.n_points, 3)), cfg.image_size, cfg.motion.fps,
                        cfg.motion.duration, **_lens(cfg))
    if points is None:
        pts, ok = cfg.scene.build(scene_key, scenario)
    else:
        pts, ok = _explicit_points(points), jnp.asarray(True)
    return eqx.tree_at(lambda s: s.points, scenario, pts), ok


def _explicit_points(points) -> jax.Array:
    pts = jnp.asarray(points, float)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise CamobsInputError(f"points must have shape (N, 3), camera-frame points at t = 0, got {pts.shape}")
    return pts


def build_noise(cfg: RunConfig):
    """The pixel-noise model of ``[noise]`` (a kind without ``build`` raises)."""
    return cfg.noise.build()


def build_measurements(cfg: RunConfig, truth: Truth, noise_key) -> Recording:
    """The truth as the camera and gyro see it: ``[noise]`` (pixel noise, gyro noise,
    the optional filter)."""
    nz = cfg.noise
    filt = LowPassFilter(nz.filter_hz) if nz.filter_hz > 0 else None
    return measure(truth, noise_key, pixel_noise=build_noise(cfg), gyro_std=nz.gyro_std, filter=filt)


def build_estimator(cfg: RunConfig, rec: Recording):
    """The ``[observer]`` estimator designed for ``rec`` (its kind's ``design``)."""
    return cfg.observer.build(rec)


def config_keys(cfg: RunConfig):
    """(scene key, noise key) from the config's seeds, as ``camobs-jax simulate`` uses them."""
    seed = getattr(cfg.scene, "seed", 0)
    return jax.random.PRNGKey(seed), jax.random.PRNGKey(cfg.noise.seed)


class RunResult(eqx.Module):
    """Everything one configured run produced."""

    truth: Truth
    measurements: Recording
    solution: ObserverSolution
    scene_ok: jax.Array

    def metrics(self, spec: MetricSpec = MetricSpec()) -> TrajectoryMetrics:
        return solution_metrics(self.solution, self.truth, spec)


def build_recording(cfg: RunConfig, scene_key, noise_key, points=None) -> tuple[Truth, Recording, jax.Array]:
    """Scenario, truth and measurements: (truth, recording, whether the scene was
    found and stays in view); ``points`` as in :func:`build_scenario`."""
    scenario, ok = build_scenario(cfg, scene_key, points)
    truth = simulate_truth(scenario)
    return truth, build_measurements(cfg, truth, noise_key), ok & jnp.all(truth.mask)


def observe(cfg: RunConfig, rec: Recording) -> ObserverSolution:
    """The ``[observer]`` estimator designed for ``rec`` and run over it as the table
    says (driver, substeps, interpolation, starting pixels); never raises on a failed
    run (its ``result`` says)."""
    ob = cfg.observer
    return solve_observer(build_estimator(cfg, rec), rec, ob.initial.array(), substeps=ob.substeps,
                          interpolation=ob.interpolation, method=ob.driver, throw=False,
                          initial_pixels=ob.initial_pixels(rec))


def simulate_run(cfg: RunConfig, scene_key, noise_key, points=None) -> RunResult:
    """The pipeline, traceable end to end (jit, vmap, traced config values). A random
    scene that was not found gives ``RESULTS.no_scene``. ``points`` (N, 3), if given,
    replaces ``[scene]`` (:func:`build_scenario`): scenes as a traced input."""
    truth, meas, ok = build_recording(cfg, scene_key, noise_key, points)
    sol = observe(cfg, meas)
    sol = eqx.tree_at(lambda s: s.result, sol, RESULTS.where(ok, sol.result, RESULTS.no_scene))
    return RunResult(truth, meas, sol, ok)


def run_metrics(cfg: RunConfig, metrics: MetricSpec, scene_key, noise_key, points=None, *,
                trajectories: bool = False) -> dict:
    """One run's numbers as a sweep stores them: every metric field, ``scene_ok``, and
    with ``trajectories`` the estimated and true intrinsics per frame (traceable; the
    body of every sweep trajectory)."""
    res = simulate_run(cfg, scene_key, noise_key, points)
    m = res.metrics(metrics)
    out = {k: getattr(m, k) for k in METRIC_FIELDS}
    out["scene_ok"] = res.scene_ok
    if trajectories:
        out["intrinsics_hat"] = res.solution.intrinsics
        out["intrinsics_true"] = res.truth.intrinsics
    return out


_simulate_run_jit = eqx.filter_jit(simulate_run)


def run_config(cfg: RunConfig, *, keys=None, check: bool = True) -> RunResult:
    """Run a configured scenario and estimator (keys default to the config's seeds).

    With ``check`` the scenario is validated on the host first (Assumption 1, every
    point in view, a random scene found), so bad input is an error before any compute."""
    scene_key, noise_key = config_keys(cfg) if keys is None else keys
    if check:
        check_config_scene(cfg, scene_key)
        est = cfg.observer
        k0 = np.asarray(est.initial.array())
        w, h = cfg.image_size
        if not (0 <= k0[2] <= w and 0 <= k0[3] <= h):
            raise CamobsInputError(f"[observer] initial: the principal point ({k0[2]:g}, {k0[3]:g}) lies outside "
                                   f"the {w}x{h} image")
    return _simulate_run_jit(traced_numbers(cfg), scene_key, noise_key)


def traced_numbers(cfg: RunConfig) -> RunConfig:
    """The config with its numbers as arrays, so that jit traces them (filter_jit
    would otherwise compile once per value)."""
    return jax.tree_util.tree_map(
        lambda x: jnp.asarray(x) if isinstance(x, (int, float)) and not isinstance(x, bool) else x, cfg)


def check_config_scene(cfg: RunConfig, scene_key) -> None:
    """On the host: the scene is found, satisfies Assumption 1 and stays in view."""
    scenario, ok = build_scenario(cfg, scene_key)
    if not bool(ok):
        raise CamobsInputError(
            f"[scene] no random scene of {cfg.n_points} points stays in the {cfg.image_size[0]}x"
            f"{cfg.image_size[1]} image for the whole run; reduce [motion] amplitude or [scene] region")
    try:
        check_scenario(scenario)
    except CamobsInputError as err:
        raise CamobsInputError(f"[scene] points: {err}") from None
