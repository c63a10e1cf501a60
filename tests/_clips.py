"""Rendered and tracked clips for the trust tests (issue 16).

Each function renders a recording with :func:`camobs_jax.video.render_demo` into a
folder the caller gives (nothing is cached here: a test passes ``tmp_path`` or a
session-scoped ``tmp_path_factory`` folder, a script its own work folder), tracks
it in-process with ``camobs-jax track VIDEO --gyro GYRO.csv --out TRACKS.npz``
(:func:`camobs_jax.cli.main`), and returns a :class:`Clip`: the
:class:`~camobs_jax.video.DemoTruth`, the tracks file and :class:`ClipStats`.

- :func:`moving_object_clip`: a rotating camera watching a scene in which a
  textured square moves on its own and carries at least 35 % of all tracked
  observations; 200 Hz gyro with a bias of 0.008 rad/s per axis, white noise 0.002
  rad/s and a 15 ms clock offset. The fit must reject the object's tracks (issue 16,
  "Must show": focal error < 0.3 %, principal point < 3 px, every object track
  rejected). Two scenes, :data:`MOVING_OBJECT_SCENES`, differ in picture, camera,
  camera motion, object texture and object path, so that a test does not tune to
  one scene; ``image_size`` scales a scene (e.g. 960×540 for a quicker clip).
- :func:`bias_offset_clip`: no moving object, gyro bias 0.01 rad/s per axis, 15 ms
  offset, 200 Hz gyro with noise 0.002 rad/s: the clip that a fit without
  ``--bias`` gets badly wrong and ``--bias --gyro-std 0.002 --time-offset`` gets
  right.

Wall time on the 2-core CPU (render + track, in-process, 2026-12-19; the first clip
of a process also pays for compiling the camera motion): 1280×720, 8 s: 23-29 s;
960×540 (``SMALL_SIZE``), 8 s: 9-10 s; the bias-and-offset clip: 5 s. The batch fits
on these tracks cost far more (3-17 min each on the moving-object clips with ~160
tracks). ``experiments/trust_clips.py`` builds every clip and runs ``estimate`` on
it.

Status of the library on them before issue 16's robust start (commit 9309902),
batch ``--bias [--gyro-std 0.002] --time-offset``: on ``crossing`` (both sizes) the
robust fit already succeeds and rejects every object track; on ``diagonal`` (both
sizes) it ends in ``nonlinear_divergence`` / ``non_finite`` near fy ≈ 0.12 × the
truth, the failure the issue reports. A test should use both.
``track_options=["--max-output-tracks", "90"]`` at ``SMALL_SIZE`` keeps the ≥ 35 %
(40-42 %) and still reproduces the failure on ``diagonal`` at 9309902 (fy 92, 5 min);
with the consensus start (the working tree at 840733a + edits, 23:25) the same fits
take 6-45 s and succeed.
"""

from __future__ import annotations

import dataclasses
import os
import time
from typing import NamedTuple, Sequence

import jax.numpy as jnp
import numpy as np

import camobs_jax as cj
import camobs_jax.video as cjv
from camobs_jax.cli import main as cli

GYRO_RATE = 200.0
GYRO_NOISE = 0.002
CLOCK_OFFSET = 0.015
# The size the moving-object scenes are written for; another image_size scales them.
REFERENCE_SIZE = (1280, 720)
# The quicker size of the default test suite; the scenes give their object's size here too.
SMALL_SIZE = (960, 540)
# The CLI's default --min-distance (px): scaled with the image, with the scene.
MIN_DISTANCE = 20.0
# A position within this many px of the object's square counts as on the object.
OBJECT_MARGIN = 2.0


@dataclasses.dataclass(frozen=True)
class ClipStats:
    """What the tracker made of a clip, against the truth.

    Per track (the tracks file's pixel columns, 0-based; ``estimate`` names them
    1-based in RESULT.json): ``object_tracks`` on the moving object in more than
    half of its observed frames; ``touched_tracks`` on it in at least 3 frames (a
    superset: it adds the static tracks the object ran over or dragged along, whose
    data are partly wrong too). ``object_observation_fraction``: the share of all
    observations (track × frame) that lie on the object (``OBJECT_MARGIN`` px);
    ``object_track_fraction``: the share of tracks in ``object_tracks``.
    ``render_s``, ``track_s``: wall time of rendering and of tracking."""

    n_tracks: int
    n_frames: int
    n_observations: int
    object_tracks: np.ndarray
    touched_tracks: np.ndarray
    object_observation_fraction: float
    object_track_fraction: float
    render_s: float
    track_s: float

    @property
    def n_object_tracks(self) -> int:
        return int(self.object_tracks.sum())

    def summary(self) -> str:
        return (f"{self.n_tracks} tracks, {self.n_frames} frames: {self.n_object_tracks} on the object "
                f"({100 * self.object_track_fraction:.0f} %, {int(self.touched_tracks.sum())} touching it), "
                f"{100 * self.object_observation_fraction:.1f} % of {self.n_observations} observations; "
                f"render {self.render_s:.1f} s, track {self.track_s:.1f} s")


class Clip(NamedTuple):
    """A rendered, tracked clip: ``truth`` (:class:`~camobs_jax.video.DemoTruth`),
    ``tracks`` (path of the tracks NPZ), ``stats`` (:class:`ClipStats`)."""

    truth: cjv.DemoTruth
    tracks: str
    stats: ClipStats


@dataclasses.dataclass(frozen=True)
class MovingObjectScene:
    """One moving-object scene, written for ``REFERENCE_SIZE`` (1280×720 px).

    Camera: ``intrinsics`` [fx, fy, u0, v0] px; rotation rate a multisine of two
    tones per axis (``omega_amplitude`` rad/s, ``omega_frequency`` Hz,
    ``omega_phase`` rad; rows x, y, z). Background: ``skimage.data.<image>``
    (``"mosaic"``: four of its pictures). Object: a square of ``object_size`` px
    (``object_size_small`` px at ``SMALL_SIZE``: the share of corners the object wins
    does not scale linearly with the image, so it was set for the ≥ 35 % there) with
    the middle of ``skimage.data.<object_image>`` at grey-level std
    ``object_contrast``, its centre on the path ``object_centre`` + ``object_amplitude``
    · sin(2π ``object_frequency`` t + ``object_phase``), turning at ``object_spin``
    rad/s from ``object_angle``. ``gyro_bias`` rad/s per axis."""

    name: str
    intrinsics: tuple[float, float, float, float]
    omega_amplitude: tuple[tuple[float, float], ...]
    omega_frequency: tuple[tuple[float, float], ...]
    omega_phase: tuple[tuple[float, float], ...]
    image: str
    object_image: str
    object_size: float
    object_size_small: float
    object_contrast: float
    object_centre: tuple[float, float]
    object_amplitude: tuple[float, float]
    object_frequency: tuple[float, float]
    object_phase: tuple[float, float]
    object_angle: float
    object_spin: float
    gyro_bias: tuple[float, float, float]

    def motion(self) -> cj.MultisineAngularVelocity:
        return cj.MultisineAngularVelocity(jnp.array(self.omega_amplitude), jnp.array(self.omega_frequency),
                                           jnp.array(self.omega_phase))

    def scaled(self, image_size: tuple[int, int]) -> tuple[np.ndarray, cjv.MovingObject, float]:
        """The intrinsics, the :class:`~camobs_jax.video.MovingObject` and the
        tracker's minimum spacing at ``image_size`` (same field of view; every
        length scaled by width / 1280 but the object's size at ``SMALL_SIZE``; the
        aspect ratio must be 16:9)."""
        w, h = image_size
        s = w / REFERENCE_SIZE[0]
        if abs(h / REFERENCE_SIZE[1] - s) > 0.01:
            raise ValueError(f"image_size {image_size} is not 16:9 like {REFERENCE_SIZE}")
        fx, fy, u0, v0 = self.intrinsics
        rw, rh = REFERENCE_SIZE
        # Same field of view; the principal point keeps its offset from the centre, scaled.
        k = np.array([fx * s, fy * s, (w - 1) / 2 + s * (u0 - (rw - 1) / 2), (h - 1) / 2 + s * (v0 - (rh - 1) / 2)])
        size = self.object_size_small if tuple(image_size) == SMALL_SIZE else self.object_size * s
        obj = cjv.MovingObject(
            size=int(round(size)),
            centre=(self.object_centre[0] * s, self.object_centre[1] * s),
            amplitude=(self.object_amplitude[0] * s, self.object_amplitude[1] * s),
            frequency=self.object_frequency, phase=self.object_phase, angle=self.object_angle,
            spin=self.object_spin, image=self.object_image, contrast=self.object_contrast)
        return k, obj, MIN_DISTANCE * s


MOVING_OBJECT_SCENES = {
    # Tilt -7..+7.5°, pan -7..+4°, roll up to 3.6°; a 130 px gravel square crossing
    # 70 % of the width (x = 640 ± 380 px) and back, over the mosaic.
    "crossing": MovingObjectScene(
        name="crossing", intrinsics=(1105.0, 1096.0, 643.5, 356.0),
        omega_amplitude=((0.20, 0.09), (0.18, 0.10), (0.04, 0.02)),
        omega_frequency=((0.29, 0.79), (0.34, 0.67), (0.21, 0.47)),
        omega_phase=((np.pi / 2, 1.3), (np.pi / 2, 2.4), (0.5, 1.7)),
        image="mosaic", object_image="gravel", object_size=130.0, object_size_small=97.5,
        object_contrast=45.0,
        object_centre=(640.0, 360.0), object_amplitude=(380.0, 150.0), object_frequency=(0.11, 0.17),
        object_phase=(-1.2, 0.4), object_angle=0.0, object_spin=0.15,
        gyro_bias=(0.008, -0.008, 0.008)),
    # Other tones and phases (tilt -4.5..+7°, pan -8.5..+7°, roll up to 4°), another
    # camera; a 160 px brick square on a diagonal path (upper right to lower left and
    # back) over the astronaut.
    "diagonal": MovingObjectScene(
        name="diagonal", intrinsics=(1092.0, 1101.0, 636.0, 363.5),
        omega_amplitude=((0.17, 0.11), (0.21, 0.08), (0.05, 0.02)),
        omega_frequency=((0.33, 0.71), (0.27, 0.83), (0.19, 0.53)),
        omega_phase=((np.pi / 2, 0.4), (np.pi / 2, 2.9), (1.1, 0.2)),
        image="astronaut", object_image="brick", object_size=160.0, object_size_small=125.0,
        object_contrast=45.0,
        object_centre=(620.0, 370.0), object_amplitude=(-360.0, 170.0), object_frequency=(0.13, 0.13),
        object_phase=(0.9, 0.9), object_angle=0.4, object_spin=-0.12,
        gyro_bias=(-0.008, 0.008, 0.008)),
}


def _track(truth: cjv.DemoTruth, folder: str, extra=()) -> str:
    tracks = os.path.join(folder, "tracks.npz")
    rc = cli(["track", truth.video_path, "--gyro", truth.gyro_path, "--out", tracks, "--no-progress", *extra])
    if rc != 0:
        raise RuntimeError(f"camobs-jax track {truth.video_path} exited {rc}")
    return tracks


def clip_stats(truth: cjv.DemoTruth, tracks: str, render_s: float = float("nan"),
               track_s: float = float("nan")) -> ClipStats:
    """:class:`ClipStats` of a tracks file against the truth it was rendered from."""
    with np.load(tracks) as data:
        px = np.asarray(data["pixels"], float)
    obs = np.isfinite(px[..., 0])
    on = truth.on_object(px, margin=OBJECT_MARGIN) & obs
    n_obs = obs.sum(axis=0)
    object_tracks = on.sum(axis=0) > 0.5 * n_obs
    return ClipStats(
        n_tracks=int(px.shape[1]), n_frames=int(px.shape[0]), n_observations=int(obs.sum()),
        object_tracks=object_tracks, touched_tracks=on.sum(axis=0) >= 3,
        object_observation_fraction=float(on.sum() / max(obs.sum(), 1)),
        object_track_fraction=float(object_tracks.mean()) if px.shape[1] else 0.0,
        render_s=float(render_s), track_s=float(track_s))


def moving_object_clip(folder, *, scene: str | MovingObjectScene = "crossing", seed: int = 0,
                       image_size: tuple[int, int] = REFERENCE_SIZE, fps: float = 30.0, duration: float = 8.0,
                       object_overrides: dict | None = None, max_tracks: int = 60,
                       track_options: Sequence[str] = ()) -> Clip:
    """Render and track a moving-object clip into ``folder`` (created).

    ``scene``: a name of :data:`MOVING_OBJECT_SCENES` or a
    :class:`MovingObjectScene`; ``image_size`` scales it (16:9, see
    :meth:`MovingObjectScene.scaled`); ``object_overrides`` replaces fields of the
    scaled :class:`~camobs_jax.video.MovingObject` (``size``, ``image``,
    ``contrast``, ``amplitude``, ...). ``seed`` draws the sensor noise (1 grey level)
    and the gyro noise. Gyro: ``GYRO_RATE`` Hz, noise ``GYRO_NOISE`` rad/s, the
    scene's bias, ``CLOCK_OFFSET`` s. Tracking: the CLI's defaults except
    ``--max-tracks max_tracks`` and ``--min-distance`` scaled with the image (20 px
    at 1280×720), then any ``track_options`` (e.g. ``["--max-output-tracks", "80"]``:
    the batch fit's cost grows with the square of the number of tracks). Check
    ``stats.object_observation_fraction`` yourself after an override or with
    ``track_options``: the ≥ 35 % holds for the scenes as given."""
    sc = MOVING_OBJECT_SCENES[scene] if isinstance(scene, str) else scene
    k, obj, min_distance = sc.scaled(image_size)
    if object_overrides:
        obj = dataclasses.replace(obj, **object_overrides)
    folder = os.fspath(folder)
    os.makedirs(folder, exist_ok=True)
    t0 = time.perf_counter()
    truth = cjv.render_demo(os.path.join(folder, f"{sc.name}.avi"), k, sc.motion(), image=sc.image,
                               image_size=tuple(image_size), fps=fps, duration=duration, moving_object=obj,
                               gyro_rate=GYRO_RATE, gyro_noise_std=GYRO_NOISE, gyro_bias=sc.gyro_bias,
                               clock_offset=CLOCK_OFFSET, seed=seed)
    t1 = time.perf_counter()
    tracks = _track(truth, folder, ["--max-tracks", str(max_tracks), "--min-distance", f"{min_distance:g}",
                                    *track_options])
    t2 = time.perf_counter()
    return Clip(truth, tracks, clip_stats(truth, tracks, t1 - t0, t2 - t1))


# The bias-and-offset clip: its own camera and motion (not a moving-object scene's).
BIAS_K = np.array([615.0, 604.0, 327.0, 243.0])
BIAS_IMAGE_SIZE = (640, 480)
BIAS = (0.010, -0.010, 0.010)
# The mosaic (native-resolution pictures) rather than the demo's upscaled cat: its
# sharper corners bring the full fit's error down from ~0.2 % to under 0.1 %.
BIAS_IMAGE = "mosaic"


def bias_motion() -> cj.MultisineAngularVelocity:
    """Tilt and pan of about ±8° and ±13° with up to 4° of roll, two tones per axis."""
    return cj.MultisineAngularVelocity(
        jnp.array([[0.30, 0.12], [0.36, 0.15], [0.045, 0.015]]),
        jnp.array([[0.35, 0.8], [0.3, 0.65], [0.2, 0.45]]),
        jnp.array([[np.pi / 2, 1.0], [np.pi / 2, 2.0], [0.0, 0.7]]),
    )


def bias_offset_clip(folder, *, seed: int = 0, duration: float = 4.0, fps: float = 30.0,
                     image: str = BIAS_IMAGE) -> Clip:
    """Render and track the bias-and-offset clip into ``folder`` (created).

    640×480 px, ``BIAS_K``, :func:`bias_motion`, ``duration`` s at ``fps``, the
    picture ``image`` (``skimage.data`` name or ``"mosaic"``) with sensor noise 1
    grey level and **no moving object** (``moving_object=False``); gyro at
    ``GYRO_RATE`` Hz with bias ``BIAS`` (0.01 rad/s per axis), white noise
    ``GYRO_NOISE`` rad/s and a ``CLOCK_OFFSET`` (15 ms) clock offset; ``seed`` draws
    both noises. Tracked with the CLI's defaults (about 100 tracks).

    What the batch fit made of it (seeds 0-2, the library of 2026-12-19): without
    ``--bias``, u0 off by about -40 px, v0 by +38 px, fx by -1.8 %, residual ~5 px,
    reported ``successful``; with ``--bias --gyro-std 0.002 --time-offset`` every
    intrinsic within 0.1 %, residual ~0.11-0.12 px."""
    folder = os.fspath(folder)
    os.makedirs(folder, exist_ok=True)
    t0 = time.perf_counter()
    truth = cjv.render_demo(os.path.join(folder, "bias_offset.avi"), BIAS_K, bias_motion(), image=image,
                               image_size=BIAS_IMAGE_SIZE, fps=fps, duration=duration, moving_object=False,
                               gyro_rate=GYRO_RATE, gyro_noise_std=GYRO_NOISE, gyro_bias=BIAS,
                               clock_offset=CLOCK_OFFSET, seed=seed)
    t1 = time.perf_counter()
    tracks = _track(truth, folder)
    t2 = time.perf_counter()
    return Clip(truth, tracks, clip_stats(truth, tracks, t1 - t0, t2 - t1))


# The lens clip (issue 17): the GoPro HERO9 Black Linear profile (Gyroflow's lens
# database: KB4 k = 0.350, 0.031, 0.298, -0.159 at fx 2533 px on 5312 px) scaled
# to 1280x720, a 20 ms rolling-shutter readout, 200 Hz gyro with bias and offset.
LENS_KB4 = (0.350, 0.031, 0.298, -0.159)
LENS_SIZE = (1280, 720)
LENS_K = np.array([2533.0 * 1280 / 5312, 2533.0 * 1280 / 5312 * 0.995, 646.0, 357.0])
LENS_READOUT = 0.020
LENS_BIAS = (0.006, -0.004, 0.003)


def lens_motion() -> cj.MultisineAngularVelocity:
    """Pan and tilt of about ±20°, roll ±6°, up to ~0.9 rad/s: the corners of a wide
    lens see the tracks that tell its distortion."""
    return cj.MultisineAngularVelocity(
        jnp.array([[0.55, 0.2], [0.65, 0.2], [0.2, 0.08]]),
        jnp.array([[0.3, 0.7], [0.25, 0.6], [0.35, 0.8]]),
        jnp.array([[0.0, 1.0], [0.5, 2.0], [1.0, 0.3]]),
    )


def lens_video_clip(folder, *, seed: int = 0, duration: float = 4.0, fps: float = 30.0,
                    image_size: tuple[int, int] = LENS_SIZE, readout: float = LENS_READOUT,
                    max_tracks: int = 100, image: str = "mosaic") -> Clip:
    """Render (through the KB4 lens, with the rolling shutter) and track the lens clip."""
    scale = image_size[0] / LENS_SIZE[0]
    k = LENS_K * scale
    cam = cj.KannalaBrandt(k, LENS_KB4)
    folder = os.fspath(folder)
    os.makedirs(folder, exist_ok=True)
    t0 = time.perf_counter()
    truth = cjv.render_demo(os.path.join(folder, "lens.avi"), k, lens_motion(), image=image,
                               image_size=tuple(image_size), fps=fps, duration=duration, moving_object=False,
                               gyro_rate=GYRO_RATE, gyro_noise_std=GYRO_NOISE, gyro_bias=LENS_BIAS,
                               clock_offset=CLOCK_OFFSET, seed=seed, camera=cam, readout=readout, margin=2.5)
    t1 = time.perf_counter()
    tracks = _track(truth, folder, ["--max-tracks", str(max_tracks), "--min-distance", f"{MIN_DISTANCE * scale:g}"])
    t2 = time.perf_counter()
    return Clip(truth, tracks, clip_stats(truth, tracks, t1 - t0, t2 - t1))
