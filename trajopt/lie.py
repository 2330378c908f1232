"""SO(3) and SE(3) tools (paper Section II-B, eq. (25) for hat/vee, eq. (20) for the exp map).

Every function is batched over leading axes: a rotation array has shape ``(..., 3, 3)``, a
rotation vector ``(..., 3)``, a pose ``(..., 4, 4)`` and a twist ``(..., 6)`` ordered
``(rho, phi)``: translational part first, rotational part second.

Formulas: Rodrigues' formula and the SE(3) left Jacobian ``V`` follow Barfoot, *State Estimation
for Robotics* (2017), Sections 7.1.3 and 7.1.5; the log near pi reads the axis off the symmetric
part of ``R`` (Shuster, "A survey of attitude representations", 1993, Section 3.1).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from trajopt.errors import InputError

Array = NDArray[np.float64]

#: Below this angle (rad) the trigonometric coefficients are evaluated by their Taylor series.
SMALL_ANGLE = 1e-4
#: Above ``pi - NEAR_PI`` the log reads its axis from the symmetric part of R.
NEAR_PI = 1e-2


def hat(w: ArrayLike) -> Array:
    """Skew matrix of a 3-vector, eq. (25): ``hat(w) @ x == cross(w, x)``.

    Parameters
    ----------
    w : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    w = np.asarray(w, dtype=float)
    if w.shape[-1:] != (3,):
        raise InputError(f"hat expects shape (..., 3), got {w.shape}")
    out = np.zeros(w.shape[:-1] + (3, 3))
    out[..., 0, 1] = -w[..., 2]
    out[..., 0, 2] = w[..., 1]
    out[..., 1, 0] = w[..., 2]
    out[..., 1, 2] = -w[..., 0]
    out[..., 2, 0] = -w[..., 1]
    out[..., 2, 1] = w[..., 0]
    return out


def vee(W: ArrayLike) -> Array:
    """Inverse of :func:`hat`, eq. (25), applied to the skew part ``(W - W^T) / 2``.

    Parameters
    ----------
    W : array_like, shape (..., 3, 3)

    Returns
    -------
    ndarray, shape (..., 3)
    """
    W = np.asarray(W, dtype=float)
    if W.shape[-2:] != (3, 3):
        raise InputError(f"vee expects shape (..., 3, 3), got {W.shape}")
    return 0.5 * np.stack(
        [W[..., 2, 1] - W[..., 1, 2], W[..., 0, 2] - W[..., 2, 0], W[..., 1, 0] - W[..., 0, 1]],
        axis=-1,
    )


def _rodrigues_coefficients(theta: Array) -> tuple[Array, Array]:
    """``a = sin(t)/t`` and ``b = (1 - cos t)/t^2``, series below :data:`SMALL_ANGLE`."""
    small = theta < SMALL_ANGLE
    t = np.where(small, 1.0, theta)
    t2 = theta * theta
    a = np.where(small, 1.0 - t2 / 6.0 + t2 * t2 / 120.0, np.sin(t) / t)
    # 2 sin^2(t/2) / t^2 avoids the cancellation in 1 - cos(t) for small t
    b = np.where(small, 0.5 - t2 / 24.0 + t2 * t2 / 720.0, 2.0 * np.sin(0.5 * t) ** 2 / (t * t))
    return a, b


def exp_so3(w: ArrayLike) -> Array:
    """Exponential map so(3) -> SO(3), Rodrigues' formula ``I + a hat(w) + b hat(w)^2``.

    Used by the exact plant ``R(k+1) = R(k) exp_so3(eps * omega(k))`` (eq. (20), notes section 3).

    Parameters
    ----------
    w : array_like, shape (..., 3)
        Rotation vectors (axis times angle, rad).

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    w = np.asarray(w, dtype=float)
    if w.shape[-1:] != (3,):
        raise InputError(f"exp_so3 expects shape (..., 3), got {w.shape}")
    theta = np.linalg.norm(w, axis=-1)
    a, b = _rodrigues_coefficients(theta)
    K = hat(w)
    eye = np.broadcast_to(np.eye(3), K.shape)
    return eye + a[..., None, None] * K + b[..., None, None] * (K @ K)


def rotation_angle(R: ArrayLike) -> Array:
    """Rotation angle in [0, pi], ``atan2(|vee(R - R^T)|, tr(R) - 1)``: accurate at 0 and at pi."""
    R = np.asarray(R, dtype=float)
    s = np.linalg.norm(vee(R), axis=-1)  # = sin(theta)
    c = 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0)  # = cos(theta)
    return np.arctan2(s, c)


def log_so3(R: ArrayLike) -> Array:
    """Principal logarithm SO(3) -> R^3 with angle in [0, pi].

    Near 0 uses ``theta / sin(theta)`` by series; near pi reads the axis from the symmetric part
    ``(R + R^T)/2 - cos(theta) I = (1 - cos theta) a a^T`` and its sign from ``vee(R)``, so the
    result stays accurate to machine precision at every angle. At exactly pi the sign is arbitrary
    (both logs are valid).

    Parameters
    ----------
    R : array_like, shape (..., 3, 3)

    Returns
    -------
    ndarray, shape (..., 3)
    """
    R = np.asarray(R, dtype=float)
    if R.shape[-2:] != (3, 3):
        raise InputError(f"log_so3 expects shape (..., 3, 3), got {R.shape}")
    theta = rotation_angle(R)
    v = vee(R)  # = sin(theta) * axis
    small = theta < SMALL_ANGLE
    t = np.where(small, 1.0, theta)
    factor = np.where(small, 1.0 + theta * theta / 6.0, t / np.where(small, 1.0, np.sin(t)))
    out = factor[..., None] * v
    near_pi = theta > np.pi - NEAR_PI
    if np.any(near_pi):
        Rn = R[near_pi]
        th = theta[near_pi]
        c = np.cos(th)
        S = 0.5 * (Rn + np.swapaxes(Rn, -1, -2)) - c[:, None, None] * np.eye(3)
        S = S / (1.0 - c)[:, None, None]  # = a a^T
        k = np.argmax(np.diagonal(S, axis1=-2, axis2=-1), axis=-1)
        col = S[np.arange(len(k)), :, k]
        axis = col / np.linalg.norm(col, axis=-1, keepdims=True)
        sign = np.where(np.einsum("ij,ij->i", axis, v[near_pi]) < 0.0, -1.0, 1.0)
        out[near_pi] = (sign * th)[:, None] * axis
    return out


def project_to_so3(M: ArrayLike) -> Array:
    """Nearest rotation in Frobenius norm: ``U diag(1, 1, det(U V^T)) V^T`` from ``M = U S V^T``.

    Parameters
    ----------
    M : array_like, shape (..., 3, 3)

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    M = np.asarray(M, dtype=float)
    if M.shape[-2:] != (3, 3):
        raise InputError(f"project_to_so3 expects shape (..., 3, 3), got {M.shape}")
    if not np.all(np.isfinite(M)):
        raise InputError("project_to_so3: M has non-finite entries")
    U, _, Vt = np.linalg.svd(M)
    d = np.sign(np.linalg.det(U @ Vt))
    d = np.where(d == 0, 1.0, d)
    D = np.ones(M.shape[:-2] + (3,))
    D[..., 2] = d
    return (U * D[..., None, :]) @ Vt


def quaternion_to_rotation(q: ArrayLike) -> Array:
    """Rotation of a unit quaternion ``q = (w, x, y, z)`` (scalar first, Hamilton convention).

    Parameters
    ----------
    q : array_like, shape (..., 4)
        Normalised internally.

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (4,):
        raise InputError(f"quaternion_to_rotation expects shape (..., 4), got {q.shape}")
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(norm == 0):
        raise InputError("quaternion_to_rotation: the zero quaternion is not a rotation")
    q = q / norm
    w, x, y, z = (q[..., k] for k in range(4))
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def random_rotation(rng: np.random.Generator, size: int | tuple[int, ...] | None = None) -> Array:
    """Haar-uniform random rotations: normalised Gaussian quaternions (uniform on S^3).

    Parameters
    ----------
    rng : numpy.random.Generator
    size : int or tuple, optional
        Leading shape; ``None`` gives one ``(3, 3)`` matrix.

    Returns
    -------
    ndarray, shape (*size, 3, 3)
    """
    shape = () if size is None else (size,) if isinstance(size, int) else tuple(size)
    return quaternion_to_rotation(rng.standard_normal(shape + (4,)))


def geodesic_distance(R1: ArrayLike, R2: ArrayLike) -> Array:
    """Riemannian distance on SO(3): the angle of ``R1^T R2`` in [0, pi]."""
    R1 = np.asarray(R1, dtype=float)
    R2 = np.asarray(R2, dtype=float)
    if R1.shape[-2:] != (3, 3) or R2.shape[-2:] != (3, 3):
        raise InputError(f"geodesic_distance expects (..., 3, 3) pairs, got {R1.shape}, {R2.shape}")
    return rotation_angle(np.swapaxes(R1, -1, -2) @ R2)


def orthogonality_error(R: ArrayLike) -> Array:
    """``|R^T R - I|_F``: how far a matrix is from O(3)."""
    R = np.asarray(R, dtype=float)
    return np.linalg.norm(np.swapaxes(R, -1, -2) @ R - np.eye(3), axis=(-2, -1))


# --------------------------------------------------------------------------------------------
# SE(3): poses as 4 x 4 homogeneous matrices [[R, t], [0, 1]]
# --------------------------------------------------------------------------------------------


def pose(R: ArrayLike, t: ArrayLike) -> Array:
    """Assemble homogeneous poses from rotations ``(..., 3, 3)`` and translations ``(..., 3)``."""
    R = np.asarray(R, dtype=float)
    t = np.asarray(t, dtype=float)
    if R.shape[-2:] != (3, 3) or t.shape[-1:] != (3,):
        raise InputError(f"pose expects R (..., 3, 3) and t (..., 3), got {R.shape}, {t.shape}")
    shape = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    T = np.zeros(shape + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def se3_compose(T1: ArrayLike, T2: ArrayLike) -> Array:
    """Group product ``T1 T2`` of poses ``(..., 4, 4)``."""
    return np.asarray(T1, dtype=float) @ np.asarray(T2, dtype=float)


def se3_inverse(T: ArrayLike) -> Array:
    """Pose inverse ``[[R^T, -R^T t], [0, 1]]``."""
    T = np.asarray(T, dtype=float)
    if T.shape[-2:] != (4, 4):
        raise InputError(f"se3_inverse expects shape (..., 4, 4), got {T.shape}")
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    return pose(Rt, -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3]))


def _left_jacobian_coefficients(theta: Array) -> tuple[Array, Array]:
    """``b = (1 - cos t)/t^2`` and ``c = (t - sin t)/t^3`` (series below SMALL_ANGLE)."""
    small = theta < SMALL_ANGLE
    t = np.where(small, 1.0, theta)
    t2 = theta * theta
    _, b = _rodrigues_coefficients(theta)
    c = np.where(small, 1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0, (t - np.sin(t)) / t**3)
    # (t - sin t)/t^3 cancels too: below 1e-2 use its series (error < 1e-17 there)
    mid = (theta >= SMALL_ANGLE) & (theta < 1e-2)
    c = np.where(mid, 1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0 - t2**3 / 362880.0, c)
    return b, c


def so3_left_jacobian(w: ArrayLike) -> Array:
    """Left Jacobian ``V(w) = I + b hat(w) + c hat(w)^2`` of SO(3) (Barfoot eq. 7.77a)."""
    w = np.asarray(w, dtype=float)
    if w.shape[-1:] != (3,):
        raise InputError(f"so3_left_jacobian expects shape (..., 3), got {w.shape}")
    b, c = _left_jacobian_coefficients(np.linalg.norm(w, axis=-1))
    K = hat(w)
    return np.eye(3) + b[..., None, None] * K + c[..., None, None] * (K @ K)


def se3_exp(xi: ArrayLike) -> Array:
    """Exponential map se(3) -> SE(3) of twists ``xi = (rho, phi)``, shape ``(..., 6)``.

    ``exp(xi) = [[exp(phi), V(phi) rho], [0, 1]]`` with ``V`` the left Jacobian of SO(3).
    """
    xi = np.asarray(xi, dtype=float)
    if xi.shape[-1:] != (6,):
        raise InputError(f"se3_exp expects shape (..., 6), got {xi.shape}")
    rho, phi = xi[..., :3], xi[..., 3:]
    t = np.einsum("...ij,...j->...i", so3_left_jacobian(phi), rho)
    return pose(exp_so3(phi), t)


def se3_log(T: ArrayLike) -> Array:
    """Logarithm SE(3) -> se(3): ``(V(phi)^{-1} t, log(R))`` with the principal rotation log.

    ``V^{-1} = I - hat(phi)/2 + (1/t^2 - (1 + cos t) / (2 t sin t)) hat(phi)^2``; the last
    coefficient equals ``1/t^2 - cot(t/2)/(2t)``, finite up to and including ``t = pi``.
    """
    T = np.asarray(T, dtype=float)
    if T.shape[-2:] != (4, 4):
        raise InputError(f"se3_log expects shape (..., 4, 4), got {T.shape}")
    phi = log_so3(T[..., :3, :3])
    theta = np.linalg.norm(phi, axis=-1)
    small = theta < SMALL_ANGLE
    t = np.where(small, 1.0, theta)
    d = np.where(small, 1.0 / 12.0 + theta**2 / 720.0, 1.0 / t**2 - 1.0 / (2.0 * t * np.tan(t / 2)))
    K = hat(phi)
    Vinv = np.eye(3) - 0.5 * K + d[..., None, None] * (K @ K)
    rho = np.einsum("...ij,...j->...i", Vinv, T[..., :3, 3])
    return np.concatenate([rho, phi], axis=-1)
