r"""The gyro's frame: the IMU-to-camera rotation R_ci, with ω_camera = R_ci ω_imu.

A real camera mounts its IMU in axes of its own (a GoPro HERO5 logs "Gyroscope
(z,x,y)"), while the model (eq 4) wants the camera frame: x right, y down, z
forward. Most mountings are a signed permutation of the axes; a small continuous
rotation on top of one (a tilted board) is refined in the batch fit.

Axis strings follow Gyroflow's IMU orientation: three letters, the i-th names the
IMU axis that becomes camera axis i, upper case as it is and lower case negated.
``"XYZ"`` is the identity; ``"yXZ"`` reads camera x = -imu y, camera y = imu x.

A real IMU is a right-handed frame, so only proper rotations (det +1) are fitted;
the 24 improper signed permutations (two columns swapped, one sign flipped) are
what a file written with wrong axes looks like, and :func:`describe` names them."""

from __future__ import annotations

import itertools

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from ._errors import CamobsInputError

AXES = "xyz"


def signed_permutations(proper: bool | None = None) -> np.ndarray:
    """The 48 signed permutation matrices (K, 3, 3), the identity first; with
    ``proper`` true (false) only the 24 with det +1 (-1)."""
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            m = np.zeros((3, 3))
            for row, (col, s) in enumerate(zip(perm, signs)):
                m[row, col] = s
            if proper is None or (np.linalg.det(m) > 0) == proper:
                out.append(m)
    return np.stack(out)


def is_signed_permutation(r: ArrayLike) -> bool:
    r = np.asarray(r, float)
    return bool(r.shape == (3, 3) and np.all(np.isin(np.round(r, 12), (-1.0, 0.0, 1.0)))
                and np.allclose(np.abs(r).sum(0), 1) and np.allclose(np.abs(r).sum(1), 1))


def axis_string(r: ArrayLike) -> str:
    """Gyroflow's orientation string of a signed permutation (``"XYZ"`` for I)."""
    r = np.asarray(r, float)
    if not is_signed_permutation(r):
        raise ValueError("not a signed permutation")
    out = ""
    for row in r:
        col = int(np.argmax(np.abs(row)))
        out += AXES[col].upper() if row[col] > 0 else AXES[col]
    return out


def from_axis_string(s: str) -> np.ndarray:
    """The matrix of a Gyroflow orientation string (see the module docstring)."""
    if not isinstance(s, str) or len(s) != 3 or sorted(s.lower()) != list(AXES):
        raise CamobsInputError(
            f"an IMU axis string names each of x, y, z once (upper case: as is, lower case: negated), "
            f"e.g. 'XYZ' (identity) or 'zxY'; got {s!r}")
    m = np.zeros((3, 3))
    for row, ch in enumerate(s):
        m[row, AXES.index(ch.lower())] = 1.0 if ch.isupper() else -1.0
    return m


def describe(r: ArrayLike) -> str:
    """``camera x = -imu z, camera y = imu x, camera z = imu y`` for a signed
    permutation (the matrix's rows), rounded entries otherwise."""
    r = np.asarray(r, float)
    if not is_signed_permutation(r):
        near = nearest_signed_permutation(r)
        return (f"{describe(near)}, turned by {np.degrees(rotation_angle(r @ near.T)):.2g} deg (R_ci = "
                + np.array2string(np.round(r, 4), separator=", ").replace("\n", "") + ")")
    parts = []
    for row, name in zip(r, AXES):
        col = int(np.argmax(np.abs(row)))
        parts.append(f"camera {name} = {'' if row[col] > 0 else '-'}imu {AXES[col]}")
    return ", ".join(parts)


def describe_columns(r: ArrayLike, n_axes: int = 3) -> str:
    """What a signed permutation does to a file's gyro columns, in the words of a
    user who wrote them: ``"omega_x and omega_y swapped"``, ``"omega_x negated"``
    (with ``n_axes`` = 2, a pan-tilt gyro: of ωx, ωy only)."""
    r = np.asarray(r, float)
    if not is_signed_permutation(r):
        return describe(r)
    if n_axes == 2:
        r = r.copy()
        r[2, 2] = 1.0
    src = [int(np.argmax(np.abs(row))) for row in r]
    sign = [float(r[i, src[i]]) for i in range(3)]
    words = []
    moved = [i for i in range(3) if src[i] != i]
    if len(moved) == 2:
        a, b = moved
        words.append(f"omega_{AXES[a]} and omega_{AXES[b]} swapped")
    elif len(moved) == 3:
        words.append("columns cycled (" + ", ".join(f"camera {AXES[i]} <- omega_{AXES[src[i]]}" for i in range(3))
                     + ")")
    negated = [f"omega_{AXES[src[i]]}" for i in range(3) if sign[i] < 0]
    if negated:
        words.append(" and ".join(negated) + " negated")
    return "; ".join(words) if words else "as written"


def parse_imu_rotation(value) -> str | np.ndarray:
    """``"auto"``, ``"identity"``, an axis string or a 3×3 rotation (nested list or
    array; must be orthonormal with det +1) -> ``"auto"`` or the matrix."""
    if isinstance(value, str):
        v = value.strip()
        if v.lower() == "auto":
            return "auto"
        if v.lower() == "identity":
            return np.eye(3)
        if "," in v or " " in v:   # nine numbers, row-major
            try:
                value = [float(c) for c in v.replace(",", " ").split()]
            except ValueError:
                raise CamobsInputError(f"imu_rotation= is not nine numbers: {value!r}") from None
        else:
            return from_axis_string(v)
    r = np.asarray(value, float)
    if r.size == 9:
        r = r.reshape(3, 3)
    if r.shape != (3, 3) or not np.all(np.isfinite(r)):
        raise CamobsInputError(f"imu_rotation must be 'auto', 'identity', an axis string or a 3x3 matrix, "
                               f"got {value!r}")
    if not np.allclose(r @ r.T, np.eye(3), atol=1e-6):
        raise CamobsInputError("imu_rotation is not orthonormal (R Rᵀ != I)")
    if np.linalg.det(r) < 0:
        raise CamobsInputError("imu_rotation has det -1: a real IMU is right-handed; if the file's columns are "
                               "swapped or negated, fix the file (or use a proper rotation)")
    return r


def cayley(phi: Float[ArrayLike, "3"]) -> Float[Array, "3 3"]:
    """The rotation C(φ) = (I - [a]×)⁻¹ (I + [a]×), a = φ/2: equal to exp([φ]×) to
    second order, smooth everywhere (no 1/|φ|), so that the fit's Jacobian at φ = 0
    is exact. Closed form I + 2/(1 + |a|²) ([a]× + [a]×²)."""
    a = 0.5 * jnp.asarray(phi)
    zero = jnp.zeros_like(a[0])
    k = jnp.stack([jnp.stack([zero, -a[2], a[1]]), jnp.stack([a[2], zero, -a[0]]),
                   jnp.stack([-a[1], a[0], zero])])
    return jnp.eye(3, dtype=k.dtype) + 2.0 / (1.0 + jnp.sum(a**2)) * (k + k @ k)


def cayley_vector(r: ArrayLike) -> np.ndarray:
    """Inverse of :func:`cayley` for a rotation of less than π."""
    r = np.asarray(r, float)
    s = 1.0 + np.trace(r)
    a = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) / s
    return 2.0 * a


def rotation_angle(r: ArrayLike) -> float:
    """The angle (rad) of a rotation matrix."""
    return float(np.arccos(np.clip((np.trace(np.asarray(r, float)) - 1.0) / 2.0, -1.0, 1.0)))


def rotate_gyro(rec, r):
    """The recording with its gyro (``omega`` and the raw stream) turned into
    another frame: ω' = R ω. A pan-tilt recording (ωz not measured) takes only a
    rotation that keeps the z axis (±), so that ω'z stays unmeasured."""
    from ._recording import Recording, is_traced

    r = jnp.asarray(r, float)
    if not rec.has_omega_z and not is_traced(r):
        rn = np.asarray(r)
        if not (np.allclose(np.abs(rn[2]), [0, 0, 1]) and np.allclose(np.abs(rn[:, 2]), [0, 0, 1])):
            raise CamobsInputError(
                "this recording's gyro measures omega_x and omega_y only (pan-tilt): its IMU rotation must keep "
                "the z axis (a turn in the x-y plane, with z -> +-z)")
    gyro = None if rec.gyro is None else rec.gyro @ r.T
    return Recording(rec.ts, rec.pixels, rec.omega @ r.T, rec.mask, image_size=rec.image_size,
                     track_ids=rec.track_ids, has_omega_z=rec.has_omega_z, gyro_t=rec.gyro_t, gyro=gyro)


def nearest_signed_permutation(r: ArrayLike) -> np.ndarray:
    """The signed permutation closest to a rotation (largest entry of each row)."""
    r = np.asarray(r, float)
    cands = signed_permutations(proper=bool(np.linalg.det(r) > 0))
    return cands[int(np.argmax(np.einsum("kij,ij->k", cands, r)))]
