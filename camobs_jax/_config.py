"""Run configurations: TOML tables parsed once into frozen, typed values.

A config has the tables ``[camera]`` (+ ``[camera.ramp]`` or ``[camera.zoom]``), ``[motion]``,
``[scene]``, ``[noise]`` and ``[observer]``; every key is documented in README.md
(the table there is generated from the declarations below: ``config_reference``).
Where a key selects a variant the table parses into one of several types:
``[motion] profile``, ``[scene]`` (``points`` or ``n_points``), ``[noise] kind``,
``[observer] kind`` (any registered estimator) and, for the paper's observer,
``[observer] gains``. Unknown keys, and keys of another variant, are errors."""

from __future__ import annotations

import dataclasses
import tomllib
from typing import no_type_check

import numpy as np

from . import _paper
from ._errors import CamobsInputError
from ._estimators import DEFAULT_KIND, KINDS, EstimatorOptions, Intrinsics
from ._limits import check_budget, simulate_bytes
from ._measurements import GaussianNoise, NoNoise, PaperGlobalNoise, StepNoise
from ._motion import MultisineAngularVelocity, PaperAngularVelocity, SampledAngularVelocity
from ._options import Options, Variants, as_doc, fail, option, parse_options, table, variants
from ._simulate import random_scene

# --- [camera] ---

@no_type_check   # validated by parse_options; sweeps put traced values in option tables
@table
class RampOptions(Options):
    """Eq 29: each intrinsic grows at ``rate`` px/s between ``start`` and ``stop``."""

    start: float = option(_paper.RAMP_START, unit="s", doc="ramp start")
    stop: float = option(_paper.RAMP_STOP, unit="s", doc="ramp stop")
    rate: np.ndarray = option([_paper.RAMP_RATE] * 4, shape=(4,), unit="px/s",
                              doc="one number for all, or { fx, fy, u0, v0 } (missing = 0)")

    def check(self, where):
        if not self.stop > self.start:
            fail(where, "stop", f"({self.stop:g} s) must be after start ({self.start:g} s)")


def _ramp_table(table):
    """``rate`` may be one number or a table { fx, fy, u0, v0 }."""
    rate = table.get("rate")
    if isinstance(rate, dict):
        unknown = sorted(set(rate) - {"fx", "fy", "u0", "v0"})
        if unknown:
            fail("camera.ramp", "rate", f"unknown key(s) {', '.join(unknown)} (allowed: fx, fy, u0, v0)")
        return dict(table, rate=[rate.get(n, 0.0) for n in ("fx", "fy", "u0", "v0")])
    if isinstance(rate, (int, float)) and not isinstance(rate, bool):
        return dict(table, rate=[rate] * 4)
    return table


@no_type_check   # validated by parse_options; sweeps put traced values in option tables
@table
class ZoomOptions(Options):
    """A zoom (issue 18): fx goes to ``fx[k]`` from ``times[k]`` to ``times[k] + transition``
    (a smootherstep), constant between; fy keeps its ratio to fx, u0 and v0 stay fixed."""

    times: np.ndarray = option(shape=("S",), traced=False, unit="s", doc="start of each transition")
    fx: np.ndarray = option(shape=("S",), lo=0, lo_open=True, unit="px",
                            doc="fx after each transition (fy follows: fy/fx stays as at t = 0)")
    transition: float = option(0.3, lo=0, lo_open=True, traced=False, unit="s", doc="length of each transition")

    def check(self, where):
        times = np.asarray(self.times, float)
        if times.size == 0:
            fail(where, "times", "must list at least one transition time")
        if np.shape(self.fx) != times.shape:
            fail(where, "fx", f"must give one focal length per time ({times.size}), got {np.size(self.fx)}")
        if times[0] < 0:
            fail(where, "times", f"must be >= 0 s (the recording starts at 0), got {times[0]:g} s")
        gaps = np.diff(times)
        if np.any(gaps < self.transition):
            k = int(np.nonzero(gaps < self.transition)[0][0])
            fail(where, "times", f"transitions must not overlap: {times[k + 1]:g} s starts less than transition = "
                                 f"{self.transition:g} s after {times[k]:g} s (times must increase by at least that)")


@no_type_check   # validated by parse_options; sweeps put traced values in option tables
@table
class CameraOptions(Options):
    fx: float = option(lo=0, lo_open=True, unit="px", doc="true focal length along x at t = 0")
    fy: float = option(lo=0, lo_open=True, unit="px", doc="true focal length along y at t = 0")
    u0: float = option(unit="px", doc="true principal point, x")
    v0: float = option(unit="px", doc="true principal point, y")
    width: int = option(_paper.IMAGE_SIZE[0], lo=1, traced=False, unit="px", doc="image width")
    height: int = option(_paper.IMAGE_SIZE[1], lo=1, traced=False, unit="px", doc="image height")
    ramp: RampOptions | None = option(None, doc="the eq 29 ramp ([camera.ramp] table)")
    zoom: ZoomOptions | None = option(None, doc="a zoom ([camera.zoom] table, or zoom = { times, fx, transition })")
    distortion: str = option("none", choices=("none", "kb4", "radtan"), traced=False,
                             doc="the lens: none (eqs 5-7), kb4 or radtan; written distortion = { model = \"kb4\", "
                                 "k = [k1, k2, k3, k4] }")
    distortion_k: np.ndarray = option([], shape=("D",), doc="the lens's coefficients (kb4: k1..k4; radtan: k1 k2 p1 "
                                                           "p2 k3), the k of the distortion table")
    readout: float = option(0.0, lo=0, unit="s", doc="rolling-shutter readout time (rows top to bottom, the frame "
                                                     "time the top row's); 0: a global shutter")

    @property
    def image_size(self) -> tuple[int, int]:
        return (self.width, self.height)

    def inactive(self) -> set[str]:
        return {"distortion_k"} if self.distortion == "none" else set()

    def check(self, where):
        from ._camera import DISTORTION_MODELS

        if self.ramp is not None and self.zoom is not None:
            fail(where, "zoom", "give either a ramp (the paper's eq 29) or a zoom, not both")
        n = DISTORTION_MODELS[self.distortion].n_distortion()
        got = int(np.size(self.distortion_k))
        if got != n:
            fail(where, "distortion", f"model {self.distortion!r} takes {n} coefficients k, got {got}")

    def intrinsics(self):
        import jax.numpy as jnp

        return jnp.stack([jnp.asarray(v, float) for v in (self.fx, self.fy, self.u0, self.v0)])


# --- [motion] ---

@no_type_check   # validated by parse_options; sweeps put traced values in option tables
@table
class _Motion(Options):
    duration: float = option(_paper.DURATION, lo=0, lo_open=True, traced=False, unit="s", doc="run length")
    fps: float = option(_paper.FPS, lo=0, lo_open=True, traced=False, unit="1/s", doc="frame rate")

    @property
    def n_frames(self) -> int:
        return int(round(self.duration * self.fps)) + 1


@no_type_check   # validated by parse_options; sweeps put traced values in option tables
@table
class PaperMotion(_Motion):
    """Eq 27 times ``amplitude``."""

    TAG = "paper"
    amplitude: float = option(1.0, lo=0, lo_open=True, doc="scale on eq 27")

    def build(self) -> PaperAngularVelocity:
        return PaperAngularVelocity(self.amplitude)


@no_type_check   # validated by parse_options; sweeps put traced values in option tables
@table
class MultisineMotion(_Motion):
    """ω_a(t) = Σ_j amplitude[a, j] sin(2π frequency[a, j] t + phase[a, j]); 2 rows
    (ωx, ωy; ωz = 0) or 3."""

    TAG = "multisine"
    amplitude: np.ndarray = option(shape=("2|3", "J"), unit="rad/s", doc="2 x J or 3 x J amplitudes")
    frequency: np.ndarray = option(shape=("2|3", "J"), traced=False, unit="Hz", doc="same shape")
    phase: np.ndarray | None = option(None, shape=("2|3", "J"), traced=False, unit="rad", doc="same shape (0)")

    def build(self) -> MultisineAngularVelocity:
        """ωz = 0 where the table gives 2 rows (padded to 3)."""
        import jax.numpy as jnp

        amp = jnp.asarray(self.amplitude, float)
        freq = jnp.asarray(self.frequency, float)
        phase = jnp.zeros_like(amp) if self.phase is None else jnp.asarray(self.phase, float)
        pad = ((0, 3 - amp.shape[0]), (0, 0))
        return MultisineAngularVelocity(jnp.pad(amp, pad), jnp.pad(freq, pad), jnp.pad(phase, pad))

    def check(self, where):
        if np.shape(self.amplitude)[0] not in (2, 3):
            fail(where, "amplitude", f"must be a 2 x J or 3 x J nested list, got shape {np.shape(self.amplitude)}")
        for key in ("frequency", "phase"):
            v = getattr(self, key)
            if v is not None and np.shape(v) != np.shape(self.amplitude):
                fail(where, key, f"must have the shape of amplitude {np.shape(self.amplitude)}, got {np.shape(v)}")


@no_type_check   # validated by parse_options; sweeps put traced values in option tables
@table
class SampledMotion(_Motion):
    """Rates at given times, linearly interpolated (held outside)."""

    TAG = "samples"
    t: np.ndarray = option(shape=("S",), traced=False, unit="s", doc="sample times")
    omega: np.ndarray = option(shape=("S", "2|3"), unit="rad/s", doc="S x 2 or S x 3 rates")

    def build(self) -> SampledAngularVelocity:
        return SampledAngularVelocity(self.t, self.omega)

    def check(self, where):
        if np.shape(self.omega) != (np.shape(self.t)[0], np.shape(self.omega)[1]) or np.shape(self.omega)[1] not in (2, 3):
            fail(where, "omega", f"must be S x 2 or S x 3 with S = len(t), got {np.shape(self.omega)}")
        if not np.all(np.diff(self.t) > 0):
            fail(where, "t", "must be strictly increasing")


MOTIONS = Variants("profile", (PaperMotion, MultisineMotion, SampledMotion), default="paper")


# --- [scene] ---

@no_type_check   # validated by parse_options; sweeps put traced values in option tables
@table
class ExplicitScene(Options):
    TAG = "points"
    points: np.ndarray = option(shape=("N", 3), traced=False, unit="m", doc="camera-frame points at t = 0")

    @property
    def n_points(self) -> int:
        return int(np.shape(self.points)[0])

    def build(self, scene_key, scenario):
        """The points, and that they are valid (always: they were given)."""
        import jax.numpy as jnp

        return jnp.asarray(self.points, float), jnp.asarray(True)

    def check(self, where):
        if self.n_points < 4:
            fail(where, "points", f"Assumption 1 violated: need N >= 4 feature points, got N = {self.n_points}")
        if np.any(np.asarray(self.points)[:, 2] <= 0):
            fail(where, "points", "every point must lie in front of the camera (Z > 0) at t = 0")


@no_type_check   # validated by parse_options; sweeps put traced values in option tables
@table
class RandomScene(Options):
    TAG = "random"
    n_points: int = option(lo=4, traced=False, why="Assumption 1 needs N >= 4 feature points",
                           doc="a random scene that satisfies Assumption 1 and stays in view")
    seed: int = option(0, lo=0, doc="PRNG seed of the scene")
    region: float = option(0.4, lo=0, lo_open=True, hi=1, doc="fraction of the image the t = 0 pixels cover")
    depth: np.ndarray = option([2.0, 5.0], shape=(2,), lo=0, lo_open=True, traced=False, unit="m",
                               doc="depth range")

    def build(self, scene_key, scenario):
        """Random points for ``scenario`` and whether a scene satisfying Assumption 1 and
        staying in view was found."""
        return random_scene(scene_key, scenario, self.n_points, region=self.region,
                            depth_range=(self.depth[0], self.depth[1]))

    def check(self, where):
        if not self.depth[1] >= self.depth[0]:
            fail(where, "depth", f"must be [near, far] with far >= near, got {self.depth.tolist()}")


def _scene_kind(table, where):
    if ("points" in table) == ("n_points" in table):
        fail(where, None, "needs exactly one of 'points' or 'n_points'")
    return "points" if "points" in table else "random"


SCENES = Variants(None, (ExplicitScene, RandomScene), select=_scene_kind)


# --- [noise] ---

@no_type_check   # validated by parse_options; sweeps put traced values in option tables
@table
class _Noise(Options):
    seed: int = option(0, lo=0, doc="PRNG seed of the noise")
    gyro_std: float = option(0.0, lo=0, unit="rad/s", doc="white gyro noise on ωx, ωy, per sample")
    filter_hz: float = option(0.0, lo=0, traced=False, unit="Hz",
                              doc="causal 2nd-order low-pass on pixels and gyro alike; 0 = off")


@no_type_check   # validated by parse_options; sweeps put traced values in option tables
@table
class NoNoiseOptions(_Noise):
    TAG = "off"

    def build(self) -> NoNoise:
        return NoNoise()


@no_type_check   # validated by parse_options; sweeps put traced values in option tables
@table
class PaperNoiseOptions(_Noise):
    """Experiment 1: variance on x of odd and y of even points, then the filter."""

    TAG = "paper"
    variance: float = option(_paper.EXP1_VARIANCE, lo=0, lo_open=True, unit="px²", doc="pixel-noise variance")
    filter_hz: float = option(_paper.EXP1_FILTER_HZ, lo=0, traced=False, unit="Hz",
                              doc="causal 2nd-order low-pass on pixels and gyro alike; 0 = off")

    def build(self) -> PaperGlobalNoise:
        return PaperGlobalNoise(self.variance)


@no_type_check   # validated by parse_options; sweeps put traced values in option tables
@table
class StepNoiseOptions(_Noise):
    """Experiment 2: one frame of noise."""

    TAG = "step"
    std: float = option(_paper.EXP2_STD, lo=0, unit="px", doc="std of the disturbed frame")
    time: float = option(_paper.EXP2_TIME, traced=False, unit="s", doc="time of the disturbed frame")

    def build(self) -> StepNoise:
        return StepNoise(self.time, self.std)


@no_type_check   # validated by parse_options; sweeps put traced values in option tables
@table
class GaussianNoiseOptions(_Noise):
    """White noise on every coordinate of every frame."""

    TAG = "gaussian"
    std: float = option(lo=0, unit="px", doc="pixel-noise std")

    def build(self) -> GaussianNoise:
        return GaussianNoise(self.std)


NOISES = Variants("kind", (NoNoiseOptions, PaperNoiseOptions, StepNoiseOptions, GaussianNoiseOptions), default="off")
OBSERVERS = Variants("kind", tuple(KINDS.values()), default=DEFAULT_KIND)


@no_type_check   # validated by parse_options; sweeps put traced values in option tables
@table
class RunConfig(Options):
    """A validated configuration: one frozen value per table."""

    camera: CameraOptions = option(doc="[camera]")
    motion: _Motion = variants(MOTIONS, default=PaperMotion())
    scene: ExplicitScene | RandomScene = variants(SCENES)
    noise: _Noise = variants(NOISES, default=NoNoiseOptions())
    observer: EstimatorOptions = variants(OBSERVERS, default=KINDS[DEFAULT_KIND]())

    @property
    def n_points(self) -> int:
        return self.scene.n_points

    @property
    def image_size(self) -> tuple[int, int]:
        return self.camera.image_size

    def check(self, where):
        self.observer.check_points(self.n_points, "observer")
        m = self.motion
        zoom = self.camera.zoom
        if zoom is not None and float(np.max(zoom.times)) + zoom.transition > m.duration:
            fail("camera.zoom", "times", f"the last transition ({float(np.max(zoom.times)):g} s + {zoom.transition:g} s) "
                                         f"ends after the recording ([motion] duration = {m.duration:g} s)")
        check_budget(f"[motion] duration = {m.duration:g} s at fps = {m.fps:g} ({m.n_frames} frames) with "
                     f"{self.n_points} points", simulate_bytes(m.n_frames, self.n_points),
                     "shorten [motion] duration, lower [motion] fps or use fewer [scene] points")

    def to_doc(self) -> dict:
        return as_doc(self)


def parse_config(doc: dict) -> RunConfig:
    """Validate a config mapping (as read from TOML) in one pass."""
    if not isinstance(doc, dict):
        raise CamobsInputError("a config must be a table")
    unknown = sorted(set(doc) - {"camera", "motion", "scene", "noise", "observer"})
    if unknown:
        raise CamobsInputError(f"unknown table(s) or key(s) at the top level: {', '.join(unknown)} "
                               "(allowed: camera, motion, scene, noise, observer)")
    if "camera" not in doc:
        raise CamobsInputError("missing [camera] table (fx, fy, u0, v0)")
    if "scene" not in doc:
        raise CamobsInputError("missing [scene] table (give points = [[X, Y, Z], ...] or n_points)")
    doc = dict(doc)
    cam = doc["camera"]
    if isinstance(cam, dict) and isinstance(cam.get("ramp"), dict):
        doc["camera"] = cam = dict(cam, ramp=_ramp_table(cam["ramp"]))
    if isinstance(cam, dict) and isinstance(cam.get("distortion"), dict):
        lens = dict(cam["distortion"])
        unknown = sorted(set(lens) - {"model", "k"})
        if unknown or "model" not in lens:
            fail("camera", "distortion", "must be a table { model = \"none\" | \"kb4\" | \"radtan\", k = [...] }"
                 + (f" (unknown key(s) {', '.join(unknown)})" if unknown else ""))
        doc["camera"] = dict({k: v for k, v in cam.items() if k != "distortion"}, distortion=lens["model"],
                             distortion_k=lens.get("k", []))
    return parse_options(RunConfig, doc, "")


def read_toml(path) -> dict:
    """A TOML file as a dict; a missing file or a syntax error names the file."""
    try:
        with open(path, "rb") as f:
            raw = f.read()
    except FileNotFoundError:
        raise CamobsInputError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise CamobsInputError(f"{path} is a folder, not a TOML file") from None
    except OSError as e:
        raise CamobsInputError(f"{path}: cannot read it ({e.strerror})") from None
    if raw.startswith(b"PK\x03\x04"):   # the zip magic: an NPZ (a RUN.npz, a tracks file) given as a config
        raise CamobsInputError(f"{path} is an NPZ/zip file, not a TOML config (a RUN.npz is drawn by "
                               "`camobs-jax plot`; a tracks file is read by `camobs-jax estimate`)")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise CamobsInputError(f"{path}: not UTF-8 text (byte 0x{raw[e.start]:02x} at offset {e.start}); a TOML "
                               "file is UTF-8") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise CamobsInputError(f"{path}: not valid TOML: {e}") from None


def load_config(path) -> RunConfig:
    return parse_config(read_toml(path))


def _default_text(f) -> str:
    if f.default is not dataclasses.MISSING:
        v = f.default
    elif f.default_factory is not dataclasses.MISSING:
        v = f.default_factory()
    else:
        return "required"
    if v is None:
        return "—"
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if dataclasses.is_dataclass(v):
        v = as_doc(v)
        return "{ " + ", ".join(f"{k} = {x:g}" for k, x in v.items()) + " }"
    if isinstance(v, str):
        return f'`"{v}"`'
    if isinstance(v, float):
        return f"{v:g}"
    return f"`{v}`"


def config_reference() -> str:
    """The README's table of every config key, generated from the declarations: the
    keys every variant of a table shares once, then each variant's own keys (and the
    shared keys whose default it changes), with unit, meaning, default and whether a
    sweep vmaps it (``value``) or compiles each value apart (``static``)."""
    from ._options import _base_type

    rows = ["| table | key | applies to | meaning | unit | default | sweep axis |", "|---|---|---|---|---|---|---|"]

    def fields(cls):
        hints = typing_hints(cls)
        for f in dataclasses.fields(cls):
            base, _ = _base_type(hints[f.name])
            if f.metadata.get("variants") is None and not (isinstance(base, type) and issubclass(base, Options)):
                yield f

    def emit(table, cls, where, base=None):
        shared = {f.name: _default_text(f) for f in fields(base)} if base is not None else {}
        for f in fields(cls):
            if f.name in shared and shared[f.name] == _default_text(f):
                continue
            m = f.metadata
            rows.append(f"| `[{table}]` | `{f.name}` | {where} | {m.get('doc', '')} | {m.get('unit', '')} | "
                        f"{_default_text(f)} | {'value' if m.get('traced', True) else 'static'} |")

    def common(classes):
        bases = [b for b in classes[0].__mro__[1:] if isinstance(b, type) and issubclass(b, Options)
                 and b is not Options and all(issubclass(c, b) for c in classes)]
        return bases[0] if bases else None

    emit("camera", CameraOptions, "")
    emit("camera.ramp", RampOptions, "")
    emit("camera.zoom", ZoomOptions, "")
    for spec, tname in ((MOTIONS, "motion"), (SCENES, "scene"), (NOISES, "noise"), (OBSERVERS, "observer")):
        base = common(spec.classes)
        if spec.tag:
            rows.append(f"| `[{tname}]` | `{spec.tag}` | | selects the variant: "
                        + ", ".join(f'`"{c.TAG}"`' for c in spec.classes) + f" | | `\"{spec.default}\"` | static |")
        if base is not None:
            emit(tname, base, "every " + (f"`{spec.tag}`" if spec.tag else "kind"))
            if tname == "observer":
                emit("observer.initial", Intrinsics, "every `kind`")
        for cls in spec.classes:
            emit(tname, cls, f"`{spec.tag} = \"{cls.TAG}\"`" if spec.tag else f"{cls.TAG} scene", base)
            for f in dataclasses.fields(cls):
                sub = f.metadata.get("variants")
                if sub is not None and sub.flatten:
                    gbase = common(sub.classes)
                    rows.append(f"| `[{tname}]` | `{sub.tag}` | `{spec.tag} = \"{cls.TAG}\"` | selects the gain design: "
                                + ", ".join(f'`"{g.TAG}"`' for g in sub.classes)
                                + f" (`explicit` is implied by `k_param` or `lambda_matrix`) | | `\"{sub.default}\"` | static |")
                    emit(tname, gbase, f"`{spec.tag} = \"{cls.TAG}\"`, every `{sub.tag}`")
                    for g in sub.classes:
                        emit(tname, g, f"`{spec.tag} = \"{cls.TAG}\"`, `{sub.tag} = \"{g.TAG}\"`", gbase)
    return "\n".join(rows)


def typing_hints(cls) -> dict:
    from ._options import _hints

    return _hints(cls)
