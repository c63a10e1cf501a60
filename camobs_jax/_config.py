"""TOML run configurations ↔ the toolkit's values, with validation.

A config has the tables [camera] (+ [camera.ramp]), [motion], [scene], [noise] and
[observer]; every key is documented in README.md. Unknown keys are errors."""

import dataclasses
import tomllib
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ._errors import CamobsInputError
from ._estimators import AbstractEstimator, Fang2011Observer
from ._gains import PAPER_K_OUTPUT, PAPER_K_PARAM, RECOMMENDED_K_OUTPUT, RECOMMENDED_RATE, gramian_gain
from ._measurements import (
    GaussianNoise,
    LowPassFilter,
    Measurements,
    NoNoise,
    PaperGlobalNoise,
    StepNoise,
    measure,
)
from ._motion import (
    ConstantIntrinsics,
    MultisineAngularVelocity,
    PaperAngularVelocity,
    RampIntrinsics,
    SampledAngularVelocity,
)
from ._simulate import Scenario, check_scenario, random_scene

_KEYS = {
    "camera": {"fx", "fy", "u0", "v0", "width", "height", "ramp"},
    "camera.ramp": {"start", "stop", "rate"},
    "motion": {"profile", "duration", "fps", "amplitude", "frequency", "phase", "t", "omega"},
    "scene": {"points", "n_points", "seed", "region", "depth"},
    "noise": {"kind", "std", "variance", "time", "seed", "filter_hz", "gyro_std"},
    "observer": {"initial", "k_output", "k_param", "lambda_matrix", "gains", "rate", "k",
                 "gain_scale", "substeps", "interpolation"},
}
_TOP = {"camera", "motion", "scene", "noise", "observer"}
_NOISE_KINDS = ("off", "paper", "step", "gaussian")
_PROFILES = ("paper", "multisine", "samples")


def _err(msg):
    raise CamobsInputError(msg)


def _check_keys(table: dict, name: str, allowed: set) -> None:
    if not isinstance(table, dict):
        _err(f"[{name}] must be a table")
    unknown = sorted(set(table) - allowed)
    if unknown:
        _err(f"unknown key(s) in [{name}]: {', '.join(unknown)} (allowed: {', '.join(sorted(allowed))})")


def _num(table, key, name, default=None, *, positive=False):
    if key not in table:
        if default is None:
            _err(f"[{name}] is missing required key '{key}'")
        return float(default)
    v = table[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        _err(f"[{name}] {key} must be a number, got {v!r}")
    if not np.isfinite(v) or (positive and v <= 0):
        _err(f"[{name}] {key} must be {'positive' if positive else 'finite'}, got {v!r}")
    return float(v)


def _array(v, name, shape=None):
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        _err(f"{name} must be numeric, got {v!r}")
    if shape is not None and a.shape != shape:
        _err(f"{name} must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        _err(f"{name} has non-finite values")
    return a


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """A validated configuration (plain Python/NumPy values, host side)."""

    intrinsics: np.ndarray               # [fx, fy, u0, v0] at t = 0
    image_size: tuple[int, int]
    ramp: dict | None                    # {"start", "stop", "rate" (4,)}
    motion: dict                         # profile and its parameters
    duration: float
    fps: float
    scene: dict                          # {"points"} or {"n_points", "seed", ...}
    noise: dict                          # {"kind", ...}
    observer: dict
    raw: dict = dataclasses.field(repr=False, default_factory=dict)

    @property
    def n_points(self) -> int:
        s = self.scene
        return len(s["points"]) if "points" in s else int(s["n_points"])


def parse_config(doc: dict) -> RunConfig:
    """Validate a config mapping (as read from TOML)."""
    _check_keys(doc, "top level", _TOP)
    cam = doc.get("camera")
    if cam is None:
        _err("missing [camera] table")
    _check_keys(cam, "camera", _KEYS["camera"])
    k = np.array([_num(cam, n, "camera", positive=n in ("fx", "fy")) for n in ("fx", "fy", "u0", "v0")])
    width = int(_num(cam, "width", "camera", 780, positive=True))
    height = int(_num(cam, "height", "camera", 582, positive=True))
    ramp = None
    if "ramp" in cam:
        r = cam["ramp"]
        _check_keys(r, "camera.ramp", _KEYS["camera.ramp"])
        rate = r.get("rate", 6.0)
        if isinstance(rate, dict):
            _check_keys(rate, "camera.ramp.rate", {"fx", "fy", "u0", "v0"})
            rate = [rate.get(n, 0.0) for n in ("fx", "fy", "u0", "v0")]
        elif isinstance(rate, (int, float)) and not isinstance(rate, bool):
            rate = [rate] * 4
        rate = _array(rate, "[camera.ramp] rate", (4,))
        start = _num(r, "start", "camera.ramp", 6.0)
        stop = _num(r, "stop", "camera.ramp", 10.0)
        if stop <= start:
            _err(f"[camera.ramp] stop ({stop}) must be after start ({start})")
        ramp = {"start": start, "stop": stop, "rate": rate}

    mot = doc.get("motion", {})
    _check_keys(mot, "motion", _KEYS["motion"])
    profile = mot.get("profile", "paper")
    if profile not in _PROFILES:
        _err(f"[motion] profile must be one of {_PROFILES}, got {profile!r}")
    duration = _num(mot, "duration", "motion", 10.0, positive=True)
    fps = _num(mot, "fps", "motion", 30.0, positive=True)
    motion = {"profile": profile}
    if profile == "paper":
        motion["amplitude"] = _num(mot, "amplitude", "motion", 1.0, positive=True)
    elif profile == "multisine":
        for key in ("amplitude", "frequency"):
            if key not in mot:
                _err(f"[motion] profile 'multisine' needs '{key}' (3 x J nested list, rad/s and Hz)")
        amp = _array(mot["amplitude"], "[motion] amplitude")
        if amp.ndim != 2 or amp.shape[0] not in (2, 3):
            _err(f"[motion] amplitude must be a 2 x J or 3 x J nested list, got shape {amp.shape}")
        freq = _array(mot["frequency"], "[motion] frequency", amp.shape)
        phase = _array(mot.get("phase", np.zeros(amp.shape)), "[motion] phase", amp.shape)
        pad = ((0, 3 - amp.shape[0]), (0, 0))
        motion.update(amplitude=np.pad(amp, pad), frequency=np.pad(freq, pad), phase=np.pad(phase, pad))
    else:
        if "t" not in mot or "omega" not in mot:
            _err("[motion] profile 'samples' needs 't' (S,) and 'omega' (S x 2 or S x 3, rad/s)")
        motion.update(t=_array(mot["t"], "[motion] t"), omega=_array(mot["omega"], "[motion] omega"))
        if motion["omega"].ndim != 2 or motion["omega"].shape != (motion["t"].shape[0], motion["omega"].shape[1]) \
                or motion["omega"].shape[1] not in (2, 3):
            _err(f"[motion] omega must be S x 2 or S x 3 with S = len(t), got {motion['omega'].shape}")
        if not np.all(np.diff(motion["t"]) > 0):
            _err("[motion] t must be strictly increasing")

    sc = doc.get("scene")
    if sc is None:
        _err("missing [scene] table (give points = [[X, Y, Z], ...] or n_points)")
    _check_keys(sc, "scene", _KEYS["scene"])
    if ("points" in sc) == ("n_points" in sc):
        _err("[scene] needs exactly one of 'points' or 'n_points'")
    if "points" in sc:
        pts = _array(sc["points"], "[scene] points")
        if pts.ndim != 2 or pts.shape[1] != 3:
            _err(f"[scene] points must be a list of [X, Y, Z], got shape {pts.shape}")
        scene = {"points": pts}
    else:
        n = sc["n_points"]
        if isinstance(n, bool) or not isinstance(n, int):
            _err(f"[scene] n_points must be an integer, got {n!r}")
        depth = _array(sc.get("depth", [2.0, 5.0]), "[scene] depth", (2,))
        scene = {"n_points": n, "seed": int(sc.get("seed", 0)),
                 "region": _num(sc, "region", "scene", 0.4, positive=True), "depth": depth}
    n_points = len(scene["points"]) if "points" in scene else scene["n_points"]
    if n_points < 4:
        _err(f"Assumption 1 violated: need N >= 4 feature points, got N = {n_points}")

    nz = doc.get("noise", {"kind": "off"})
    _check_keys(nz, "noise", _KEYS["noise"])
    kind = nz.get("kind", "off")
    if kind not in _NOISE_KINDS:
        _err(f"[noise] kind must be one of {_NOISE_KINDS}, got {kind!r}")
    noise = {"kind": kind, "seed": int(nz.get("seed", 0)),
             "gyro_std": _num(nz, "gyro_std", "noise", 0.0)}
    if noise["gyro_std"] < 0:
        _err("[noise] gyro_std must be >= 0")
    if kind == "paper":
        noise["variance"] = _num(nz, "variance", "noise", 0.1, positive=True)
    if kind in ("gaussian", "step"):
        noise["std"] = _num(nz, "std", "noise", 3.0 if kind == "step" else None)
        if noise["std"] < 0:
            _err("[noise] std must be >= 0")
    if kind == "step":
        noise["time"] = _num(nz, "time", "noise", 6.0)
    noise["filter_hz"] = _num(nz, "filter_hz", "noise", 5.0 if kind == "paper" else 0.0)
    if noise["filter_hz"] < 0:
        _err("[noise] filter_hz must be >= 0 (0 disables the filter)")

    ob = doc.get("observer", {})
    _check_keys(ob, "observer", _KEYS["observer"])
    init = ob.get("initial", {"fx": 500.0, "fy": 510.0, "u0": 400.0, "v0": 300.0})
    _check_keys(init, "observer.initial", {"fx", "fy", "u0", "v0"})
    initial = np.array([_num(init, n, "observer.initial", positive=n in ("fx", "fy"))
                        for n in ("fx", "fy", "u0", "v0")])
    obs = {"initial": initial,
           "gain_scale": _num(ob, "gain_scale", "observer", 1.0, positive=True),
           "substeps": int(_num(ob, "substeps", "observer", 10, positive=True)),
           "interpolation": ob.get("interpolation", "linear")}
    if obs["interpolation"] not in ("linear", "cubic"):
        _err(f"[observer] interpolation must be 'linear' or 'cubic', got {obs['interpolation']!r}")
    gains = ob.get("gains", "recommended" if not ({"k_param", "lambda_matrix"} & set(ob)) else "explicit")
    if gains not in ("paper", "recommended", "explicit"):
        _err(f"[observer] gains must be 'paper', 'recommended' or omitted, got {gains!r}")
    if "k_param" in ob and "lambda_matrix" in ob:
        _err("[observer] give either k_param (diagonal Λ) or lambda_matrix, not both")
    m = 2 * n_points - 2
    if "k_output" in ob:
        ko = _array(ob["k_output"], "[observer] k_output")
        if ko.shape != (m,):
            _err(f"[observer] k_output needs 2N-2 = {m} values for N = {n_points} points, got {ko.size}")
    else:
        ko = np.full(m, float(ob.get("k", PAPER_K_OUTPUT if gains == "paper" else RECOMMENDED_K_OUTPUT)))
    if np.any(ko <= 0):
        _err(f"[observer] output gains k_output must be positive, got {ko.tolist()}")
    obs["k_output"] = ko
    if gains == "explicit":
        if "k_param" in ob:
            kp = _array(ob["k_param"], "[observer] k_param")
            if kp.shape != (6,):
                _err(f"[observer] k_param needs 6 values, got {kp.size}")
            if np.any(kp <= 0):
                _err(f"[observer] parameter gains k_param must be positive, got {kp.tolist()}")
            lam = np.diag(kp)
        else:
            lam = _array(ob["lambda_matrix"], "[observer] lambda_matrix", (6, 6))
            if not np.allclose(lam, lam.T, rtol=1e-10, atol=0):
                _err("[observer] lambda_matrix must be symmetric")
            if np.linalg.eigvalsh(lam).min() <= 0:
                _err("[observer] lambda_matrix must be positive definite")
        obs["lambda"] = lam
    elif gains == "paper":
        obs["lambda"] = np.diag(PAPER_K_PARAM)
    else:
        obs["rate"] = _num(ob, "rate", "observer", RECOMMENDED_RATE, positive=True)
    obs["gains"] = gains
    return RunConfig(k, (width, height), ramp, motion, duration, fps, scene, noise, obs, doc)


def read_toml(path) -> dict:
    """A TOML file as a dict; a syntax error names the file."""
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        _err(f"{path}: not valid TOML: {e}")


def load_config(path) -> RunConfig:
    return parse_config(read_toml(path))


# --- builders: config -> values (array leaves may be overridden for sweeps) ---

def build_omega(cfg: RunConfig, amplitude: Any = None):
    m = cfg.motion
    if m["profile"] == "paper":
        return PaperAngularVelocity(m["amplitude"] if amplitude is None else amplitude)
    if m["profile"] == "multisine":
        scale = 1.0 if amplitude is None else amplitude
        return MultisineAngularVelocity(scale * jnp.asarray(m["amplitude"]), jnp.asarray(m["frequency"]),
                                        jnp.asarray(m["phase"]))
    om = jnp.asarray(m["omega"]) * (1.0 if amplitude is None else amplitude)
    return SampledAngularVelocity(m["t"], om)


def build_intrinsics_schedule(cfg: RunConfig):
    k = jnp.asarray(cfg.intrinsics)
    if cfg.ramp is None:
        return ConstantIntrinsics(k)
    return RampIntrinsics(k, jnp.asarray(cfg.ramp["rate"]), cfg.ramp["start"], cfg.ramp["stop"])


def build_scenario(cfg: RunConfig, *, key=None, amplitude=None, check: bool = True) -> Scenario:
    """The scenario; a random scene (``n_points``) draws from ``key`` or the config seed."""
    omega = build_omega(cfg, amplitude)
    sched = build_intrinsics_schedule(cfg)
    if "points" in cfg.scene:
        pts = jnp.asarray(cfg.scene["points"])
        sc = Scenario(sched, omega, pts, cfg.image_size, cfg.fps, cfg.duration)
        if check:
            check_scenario(sc)
        return sc
    n = cfg.scene["n_points"]
    sc = Scenario(sched, omega, jnp.zeros((n, 3)), cfg.image_size, cfg.fps, cfg.duration)
    key = jax.random.PRNGKey(cfg.scene["seed"]) if key is None else key
    pts, ok = random_scene(key, sc, n, region=cfg.scene["region"],
                           depth_range=tuple(float(d) for d in cfg.scene["depth"]))
    if check and not bool(ok):
        _err(f"no random scene of {n} points stays in the {cfg.image_size[0]}x{cfg.image_size[1]} image "
             "for the whole run; reduce [motion] amplitude or [scene] region")
    return Scenario(sched, omega, pts, cfg.image_size, cfg.fps, cfg.duration)


def noise_model(cfg: RunConfig, std=None):
    nz = cfg.noise
    if nz["kind"] == "off":
        return NoNoise()
    if nz["kind"] == "paper":
        return PaperGlobalNoise(nz["variance"] if std is None else std**2)
    if nz["kind"] == "gaussian":
        return GaussianNoise(nz["std"] if std is None else std)
    return StepNoise(nz["time"], nz["std"] if std is None else std)


def build_measurements(cfg: RunConfig, truth, *, key=None, std=None) -> Measurements:
    nz = cfg.noise
    key = jax.random.PRNGKey(nz["seed"]) if key is None else key
    filt = LowPassFilter(nz["filter_hz"]) if nz["filter_hz"] > 0 else None
    return measure(truth, key, pixel_noise=noise_model(cfg, std), gyro_std=nz["gyro_std"], filter=filt)


def build_estimator(cfg: RunConfig, meas: Measurements, *, gain_scale=None) -> AbstractEstimator:
    ob = cfg.observer
    scale = ob["gain_scale"] if gain_scale is None else gain_scale
    if ob["gains"] == "recommended":
        lam = gramian_gain(meas, jnp.asarray(ob["initial"]), ob["rate"] * float(np.mean(ob["k_output"])))
    else:
        lam = jnp.asarray(ob["lambda"])
    return Fang2011Observer(jnp.asarray(ob["k_output"]), scale * lam)
