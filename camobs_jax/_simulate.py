"""Ground truth for a scenario, independent of the observer's equations.

Static 3-D points are rotated exactly (the quaternion kinematics of ω, integrated
with RK4 substeps whose error is at round-off level for these rates) and
projected with the possibly time-varying A(t). Nothing here uses eq 11."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float

from . import _paper
from ._camera import CameraModel, Pinhole, project
from ._errors import CamobsInputError
from ._kinematics import quaternion_rate, rotation_from_quaternion
from ._motion import (
    AbstractAngularVelocity,
    AbstractIntrinsicsSchedule,
    ConstantIntrinsics,
    PaperAngularVelocity,
)
from ._recording import Recording
from ._scene import check_assumption_1, collinearity_margin, random_bearings


class Scenario(eqx.Module):
    """A pan-tilt run: true intrinsics schedule, body rates, points at t = 0
    (camera frame, metres), image size in px, frame rate and duration; the lens
    (:mod:`camobs_jax._camera`, default the paper's pinhole) with its ``distortion``
    coefficients, and a rolling shutter's ``readout`` time (s, 0: global)."""

    intrinsics: AbstractIntrinsicsSchedule
    omega: AbstractAngularVelocity
    points: Float[Array, "N 3"]
    image_size: tuple[int, int] = eqx.field(static=True, default=(780, 582))
    fps: float = eqx.field(static=True, default=30.0)
    duration: float = eqx.field(static=True, default=10.0)
    lens: type[CameraModel] = eqx.field(static=True, default=Pinhole)
    distortion: Float[Array, " D"] | None = None
    readout: Float[Array, ""] | float = 0.0

    @property
    def n_frames(self) -> int:
        return int(round(self.duration * self.fps)) + 1

    def frame_times(self) -> Float[Array, " T"]:
        return jnp.arange(self.n_frames) / self.fps


class Truth(eqx.Module):
    """True pixels, body rates and intrinsics at the frame times: the fields of a
    :class:`~camobs_jax._recording.Recording` (``mask`` = in front of the camera and
    inside the image) plus ``intrinsics`` (T, 4) = [fx, fy, u0, v0](t)."""

    ts: Float[Array, " T"]
    pixels: Float[Array, "T N 2"]
    omega: Float[Array, "T 3"]
    mask: Bool[Array, "T N"]
    intrinsics: Float[Array, "T 4"]
    image_size: tuple[int, int] = eqx.field(static=True)

    @property
    def n_frames(self) -> int:
        return self.ts.shape[-1]

    @property
    def n_points(self) -> int:
        return self.pixels.shape[-2]

    def recording(self, *, has_omega_z: bool = False) -> Recording:
        """The noise-free recording: true pixels (0 where not visible) and true rates.
        ``has_omega_z`` only labels whether ωz counts as measured."""
        pixels = jnp.where(self.mask[..., None], self.pixels, 0.0)
        return Recording(self.ts, pixels, self.omega, self.mask, image_size=self.image_size,
                         has_omega_z=has_omega_z)


def frame_rotations(omega: AbstractAngularVelocity, ts, substeps: int = 16):
    """Q(t_k) with Q' = -[ω]× Q, Q(0) = I, by RK4 on the unit quaternion."""

    def rk4(q, t, h):
        k1 = quaternion_rate(q, omega(t))
        k2 = quaternion_rate(q + 0.5 * h * k1, omega(t + 0.5 * h))
        k3 = quaternion_rate(q + 0.5 * h * k2, omega(t + 0.5 * h))
        k4 = quaternion_rate(q + h * k3, omega(t + h))
        q = q + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return q / jnp.linalg.norm(q)

    def frame(q, interval):
        t0, t1 = interval
        h = (t1 - t0) / substeps

        def sub(j, q):
            return rk4(q, t0 + j * h, h)

        q = jax.lax.fori_loop(0, substeps, sub, q)
        return q, q

    q0 = jnp.array([1.0, 0.0, 0.0, 0.0])
    _, qs = jax.lax.scan(frame, q0, (ts[:-1], ts[1:]))
    qs = jnp.concatenate([q0[None], qs])
    return jax.vmap(rotation_from_quaternion)(qs)


def _project_all(scenario: Scenario, rotations, ts):
    ks = jax.vmap(scenario.intrinsics)(ts)
    cam = jnp.einsum("tij,nj->tni", rotations, scenario.points)
    w, h = scenario.image_size
    if scenario.lens is Pinhole and scenario.distortion is None and not _nonzero(scenario.readout):
        pixels = project(ks[:, None, :], cam)   # eq 6, as the paper writes it
    else:
        pixels, cam = _lens_pixels(scenario, ks, cam, ts)
    visible = (
        (cam[..., 2] > 0)
        & (pixels[..., 0] >= 0) & (pixels[..., 0] <= w)
        & (pixels[..., 1] >= 0) & (pixels[..., 1] <= h)
    )
    return pixels, ks, visible


def _nonzero(v) -> bool:
    return not (isinstance(v, (int, float)) and v == 0.0)


def _lens_pixels(scenario: Scenario, ks, cam, ts):
    """Pixels through the lens, each row exposed ρ v/H after the frame's top row: the
    ray turned by exp(-[ω τ]×), ω at the midpoint t + τ/2 (exact to O(τ³)), the row
    found by three fixed-point rounds from the global-shutter one."""
    from ._kinematics import rotate_vectors

    n_d = scenario.lens.n_distortion()
    dist = jnp.zeros(n_d) if scenario.distortion is None else jnp.asarray(scenario.distortion, float)
    _, h = scenario.image_size

    def pix(k, m):
        return scenario.lens(k, dist).project(m)

    pixels = jax.vmap(pix)(ks, cam)
    rho = jnp.asarray(scenario.readout, float)
    m = cam
    for _ in range(3):
        tau = rho * jnp.clip(pixels[..., 1], 0.0, h) / h
        w_mid = jax.vmap(jax.vmap(scenario.omega))(ts[:, None] + 0.5 * tau)
        m = rotate_vectors(-w_mid * tau[..., None], cam)
        pixels = jax.vmap(pix)(ks, m)
    return pixels, m


@eqx.filter_jit
def simulate_truth(scenario: Scenario, substeps: int = 16) -> Truth:
    """Exact-rotation truth at the frame times of ``scenario``."""
    ts = scenario.frame_times()
    rotations = frame_rotations(scenario.omega, ts, substeps)
    pixels, ks, visible = _project_all(scenario, rotations, ts)
    omega = jax.vmap(scenario.omega)(ts)
    return Truth(ts, pixels, omega, visible, ks, scenario.image_size)


def check_scenario(scenario: Scenario) -> Truth:
    """Simulate and enforce Assumption 1 at t = 0 and visibility throughout."""
    pts = np.asarray(scenario.points)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise CamobsInputError(f"scene points must have shape (N, 3), got {pts.shape}")
    if np.any(pts[:, 2] <= 0):
        raise CamobsInputError("scene points must lie in front of the camera (Z > 0) at t = 0")
    truth = simulate_truth(scenario)
    check_assumption_1(truth.pixels[0], what="scene points")
    vis = np.asarray(truth.mask)
    if not vis.all():
        bad = sorted(set(np.nonzero(~vis)[1].tolist()))
        first = float(truth.ts[np.nonzero(~vis.all(axis=1))[0][0]])
        raise CamobsInputError(
            f"scene points {[b + 1 for b in bad]} leave the {scenario.image_size[0]}x"
            f"{scenario.image_size[1]} image (first at t = {first:.3f} s)"
        )
    return truth


@eqx.filter_jit
def random_scene(
    key,
    scenario: Scenario,
    n_points: int,
    *,
    candidates: int = 16,
    region: float | Float[ArrayLike, ""] = 0.4,
    depth_range: tuple = (2.0, 5.0),
    min_margin: float = 0.05,
):
    """A random scene that satisfies Assumption 1 and stays in view throughout.

    Draws ``candidates`` point sets (pixels uniform in the central ``region`` of the
    frame at t = 0) and keeps the first that has a collinearity margin above
    ``min_margin`` and is visible at about 40 evenly spaced frames (screening every
    frame of every candidate costs more than observing the scene); the chosen one is
    then checked at every frame, and ``ok`` is false if it leaves the image between
    the screened frames. Returns ``(points, ok)``; vmap over ``key`` for many scenes.
    ``scenario.points`` is ignored."""
    ts = scenario.frame_times()
    rotations = frame_rotations(scenario.omega, ts)
    k0 = scenario.intrinsics(0.0)
    keys = jax.random.split(key, candidates)
    cands = jax.vmap(
        lambda kk: random_bearings(kk, n_points, k0, scenario.image_size, region=region,
                                   depth_range=depth_range)
    )(keys)
    stride = max(1, ts.shape[0] // 40)
    sub = np.unique(np.append(np.arange(0, ts.shape[0], stride), ts.shape[0] - 1))

    def visible_at(points, frames):
        sc = eqx.tree_at(lambda s: s.points, scenario, points)
        pixels, _, visible = _project_all(sc, rotations[frames], ts[frames])
        return pixels, visible

    def score(points):
        pixels, visible = visible_at(points, sub)
        return jnp.all(visible) & (collinearity_margin(pixels[0]) > min_margin)

    good = jax.vmap(score)(cands)
    idx = jnp.argmax(good)
    chosen = cands[idx]
    return chosen, good[idx] & jnp.all(visible_at(chosen, np.arange(ts.shape[0]))[1])


def paper_scenario(points=_paper.POINTS, *, key=None, n_points: int = 4, duration: float = _paper.DURATION,
                   intrinsics: AbstractIntrinsicsSchedule | None = None) -> Scenario:
    """Section 4's setting (eqs 26-27): 780×582, (fx, fy, u0, v0) = (710, 700, 390, 290),
    30 fps, eq 27 motion. ``points`` (N, 3) (default: the toolkit's 4-point paper scene,
    ``_paper.POINTS``), or ``points=None`` and a random valid scene from ``key``."""
    if intrinsics is None:
        intrinsics = ConstantIntrinsics(jnp.asarray(_paper.INTRINSICS))
    sc = Scenario(intrinsics, PaperAngularVelocity(),
                  jnp.zeros((n_points, 3)) if points is None else jnp.asarray(points, float),
                  _paper.IMAGE_SIZE, _paper.FPS, duration)
    if points is None:
        if key is None:
            raise CamobsInputError("paper_scenario needs either points or key")
        pts, ok = random_scene(key, sc, n_points)
        if not bool(ok):
            raise CamobsInputError("no valid random scene found; try another key")
        sc = eqx.tree_at(lambda s: s.points, sc, pts)
    return sc
