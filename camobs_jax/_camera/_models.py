r"""Camera models: the paper's pinhole and two lenses with distortion.

Each model maps a ray :math:`m = (X, Y, Z)` in the camera frame to a pixel
:math:`p = (f_x x_d + u_0,\ f_y y_d + v_0)`, where :math:`(x_d, y_d)` are the
distorted normalised coordinates of the model:

- :class:`Pinhole`: :math:`x_d = X/Z`, :math:`y_d = Y/Z` (eqs 5-7 of the paper);
- :class:`KannalaBrandt` (OpenCV ``fisheye``, Gyroflow ``opencv_fisheye``):
  :math:`\theta = \operatorname{atan2}(\sqrt{X^2+Y^2}, Z)`,
  :math:`\theta_d = \theta (1 + k_1\theta^2 + k_2\theta^4 + k_3\theta^6 + k_4\theta^8)`,
  :math:`(x_d, y_d) = \theta_d (X, Y) / \sqrt{X^2+Y^2}`;
- :class:`RadialTangential` (OpenCV's standard model, ROS ``plumb_bob``), with
  :math:`x = X/Z`, :math:`y = Y/Z`, :math:`r^2 = x^2 + y^2`:
  :math:`x_d = x (1 + k_1 r^2 + k_2 r^4 + k_3 r^6) + 2 p_1 x y + p_2 (r^2 + 2x^2)`,
  :math:`y_d = y (1 + k_1 r^2 + k_2 r^4 + k_3 r^6) + p_1 (r^2 + 2y^2) + 2 p_2 x y`,
  coefficients in OpenCV's order ``(k1, k2, p1, p2, k3)``.

``unproject`` inverts ``project`` up to the ray's length and returns unit rays: in
closed form for the pinhole, by a fixed number of Newton steps otherwise (20, after
30 bisections of the invertible range for KB4; in
float64 the round trip is exact to 1e-9 px wherever the lens is invertible:
:math:`d\theta_d/d\theta > 0` for KB4, a non-singular distortion Jacobian for the
radial-tangential model). A model is an ``eqx.Module`` holding its parameters, so it
can be built inside traced code from a parameter vector (:meth:`from_params`) and
differentiated; the Jacobians are by autodiff (tested against finite differences).
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

NEWTON_STEPS = 20
BISECTIONS = 30
_TINY = 1e-12   # radius (normalised units) below which the series form is used


def _lead(v, x):
    """``v`` (2,) shaped to broadcast against ``x`` (..., 2) without rank promotion."""
    return jnp.reshape(v, (1,) * (x.ndim - 1) + v.shape)


class CameraModel(eqx.Module):
    """Intrinsics ``k = [fx, fy, u0, v0]`` (px) and distortion coefficients ``dist``."""

    k: Float[Array, "4"]
    dist: Float[Array, " D"]

    name: ClassVar[str] = ""
    coefficient_names: ClassVar[tuple[str, ...]] = ()

    def __init__(self, k, dist=None):
        self.k = jnp.asarray(k, float)
        n = len(self.coefficient_names)
        self.dist = jnp.zeros(n) if dist is None else jnp.asarray(dist, float).reshape(n)

    @classmethod
    def n_distortion(cls) -> int:
        return len(cls.coefficient_names)

    @classmethod
    def from_params(cls, params: Float[ArrayLike, " P"]) -> "CameraModel":
        """The model from its parameter vector ``[fx, fy, u0, v0, *dist]``."""
        params = jnp.asarray(params)
        return cls(params[:4], params[4:])

    @property
    def params(self) -> Float[Array, " P"]:
        return jnp.concatenate([self.k, self.dist])

    # -- the lens (normalised coordinates) -------------------------------------------
    def distort_ray(self, m: Float[Array, "*batch 3"]) -> Float[Array, "*batch 2"]:
        raise NotImplementedError

    def undistort(self, xd: Float[Array, "*batch 2"]) -> Float[Array, "*batch 3"]:
        """Unit rays whose :meth:`distort_ray` is ``xd``."""
        raise NotImplementedError

    # -- pixels ----------------------------------------------------------------------
    def project(self, m: Float[ArrayLike, "*batch 3"]) -> Float[Array, "*batch 2"]:
        """Pixels of rays ``m`` (any length, in front of the camera)."""
        xd = self.distort_ray(jnp.asarray(m, float))
        return xd * _lead(self.k[:2], xd) + _lead(self.k[2:4], xd)

    def unproject(self, p: Float[ArrayLike, "*batch 2"]) -> Float[Array, "*batch 3"]:
        """Unit rays of pixels ``p`` (inverse of :meth:`project` up to length)."""
        p = jnp.asarray(p, float)
        xd = (p - _lead(self.k[2:4], p)) / _lead(self.k[:2], p)
        return self.undistort(xd)

    def ray_jacobian(self, m: Float[ArrayLike, "3"]) -> Float[Array, "2 3"]:
        """∂p/∂m at one ray (autodiff)."""
        return jax.jacfwd(self.project)(jnp.asarray(m, float))

    def param_jacobian(self, m: Float[ArrayLike, "3"]) -> Float[Array, "2 P"]:
        """∂p/∂[fx, fy, u0, v0, *dist] at one ray (autodiff)."""
        cls = type(self)
        return jax.jacfwd(lambda q: cls.from_params(q).project(m))(self.params)


class Pinhole(CameraModel):
    """The paper's camera, eqs 5-7: no distortion."""

    name: ClassVar[str] = "none"
    coefficient_names: ClassVar[tuple[str, ...]] = ()

    def distort_ray(self, m):
        return m[..., :2] / m[..., 2:3]

    def undistort(self, xd):
        ray = jnp.concatenate([xd, jnp.ones_like(xd[..., :1])], axis=-1)
        return ray / jnp.linalg.norm(ray, axis=-1, keepdims=True)


def _safe_norm(v):
    """|v| over the last axis, with a finite gradient at 0 (double-where)."""
    r2 = jnp.sum(v * v, axis=-1)
    small = r2 < _TINY**2
    return jnp.sqrt(jnp.where(small, 1.0, r2)), small, r2


class KannalaBrandt(CameraModel):
    """Equidistant fisheye with 4 coefficients (OpenCV ``fisheye``, Kannala & Brandt
    2006; Gyroflow's ``opencv_fisheye``; Kalibr's and ROS's ``equidistant``)."""

    name: ClassVar[str] = "kb4"
    coefficient_names: ClassVar[tuple[str, ...]] = ("k1", "k2", "k3", "k4")

    def theta_d(self, theta):
        t2 = theta * theta
        k1, k2, k3, k4 = (self.dist[i] for i in range(4))
        return theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))

    def distort_ray(self, m):
        r, small, r2 = _safe_norm(m[..., :2])
        z = m[..., 2]
        theta = jnp.arctan2(r, z)
        # θ_d / r; near the axis θ/r → 1/z - r²/(3z³) (atan series).
        scale = jnp.where(small, (1.0 / z - r2 / (3 * z**3)), self.theta_d(theta) / r)
        return m[..., :2] * scale[..., None]

    def undistort(self, xd):
        rd, small, _ = _safe_norm(xd)
        rd = jnp.where(small, 0.0, rd)
        dt = jnp.vectorize(jax.grad(self.theta_d))
        # θ_d(θ) increases on [0, θ_max]: bisection there brackets the root whatever the
        # coefficients (Newton from θ = θ_d overshoots strong lenses), Newton polishes it.
        hi0 = jnp.broadcast_to(self.max_angle(), rd.shape)

        def bisect(bounds, _):
            lo, hi = bounds
            mid = 0.5 * (lo + hi)
            below = self.theta_d(mid) < rd
            return (jnp.where(below, mid, lo), jnp.where(below, hi, mid)), None

        (lo, hi), _ = jax.lax.scan(bisect, (jnp.zeros_like(rd), hi0), None, length=BISECTIONS)

        def newton(theta, _):
            return jnp.clip(theta - (self.theta_d(theta) - rd) / dt(theta), lo, hi), None

        theta, _ = jax.lax.scan(newton, 0.5 * (lo + hi), None, length=NEWTON_STEPS)
        # sin θ / θ_d → 1 on the axis, where θ = θ_d to first order.
        s = jnp.where(small, 1.0, jnp.sin(theta) / jnp.where(small, 1.0, rd))
        return jnp.concatenate([xd * s[..., None], jnp.cos(theta)[..., None]], axis=-1)

    def max_angle(self, limit: float = jnp.pi) -> Float[Array, ""]:
        """The angle from the axis (rad) up to which θ_d(θ) increases: the field in
        which the lens is invertible (first zero of dθ_d/dθ, or ``limit``)."""
        grid = jnp.linspace(0.0, limit, 20001)
        d = jnp.vectorize(jax.grad(self.theta_d))(grid)
        bad = d <= 0
        return jnp.where(jnp.any(bad), grid[jnp.argmax(bad)], limit)


class RadialTangential(CameraModel):
    """Brown-Conrady radial (k1, k2, k3) and tangential (p1, p2) distortion, in
    OpenCV's coefficient order ``(k1, k2, p1, p2, k3)`` (ROS ``plumb_bob``)."""

    name: ClassVar[str] = "radtan"
    coefficient_names: ClassVar[tuple[str, ...]] = ("k1", "k2", "p1", "p2", "k3")

    def distort_normalised(self, xy):
        k1, k2, p1, p2, k3 = (self.dist[i] for i in range(5))
        x, y = xy[..., 0], xy[..., 1]
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return jnp.stack([xd, yd], axis=-1)

    def distort_ray(self, m):
        return self.distort_normalised(m[..., :2] / m[..., 2:3])

    def undistort(self, xd):
        flat = xd.reshape(-1, 2)
        jac = jax.vmap(jax.jacfwd(self.distort_normalised))

        def newton(xy, _):
            f = self.distort_normalised(xy) - flat
            j = jac(xy)
            det = j[:, 0, 0] * j[:, 1, 1] - j[:, 0, 1] * j[:, 1, 0]
            dx = (j[:, 1, 1] * f[:, 0] - j[:, 0, 1] * f[:, 1]) / det
            dy = (-j[:, 1, 0] * f[:, 0] + j[:, 0, 0] * f[:, 1]) / det
            return xy - jnp.stack([dx, dy], axis=-1), None

        xy, _ = jax.lax.scan(newton, flat, None, length=NEWTON_STEPS)
        ray = jnp.concatenate([xy, jnp.ones_like(xy[:, :1])], axis=-1)
        ray = ray / jnp.linalg.norm(ray, axis=-1, keepdims=True)
        return ray.reshape(*xd.shape[:-1], 3)


DISTORTION_MODELS: dict[str, type[CameraModel]] = {
    "none": Pinhole, "kb4": KannalaBrandt, "radtan": RadialTangential,
}


def camera_model(name: str, k, dist=None) -> CameraModel:
    """The model called ``name`` (``none``, ``kb4``, ``radtan``) with intrinsics ``k``
    and coefficients ``dist``; raises ``ValueError`` naming the models for another name
    or a wrong number of coefficients."""
    if name not in DISTORTION_MODELS:
        raise ValueError(f"unknown distortion model {name!r}: choose one of {', '.join(DISTORTION_MODELS)}")
    cls = DISTORTION_MODELS[name]
    if dist is not None and len(jnp.atleast_1d(jnp.asarray(dist))) != cls.n_distortion():
        raise ValueError(f"distortion model {name!r} takes {cls.n_distortion()} coefficients "
                         f"({', '.join(cls.coefficient_names) or 'none'}), got {len(jnp.atleast_1d(jnp.asarray(dist)))}")
    return cls(k, dist)
