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
        Skew-symmetric: ``hat(w).T == -hat(w)``.

    Raises
    ------
    InputError
        If the last axis is not of length 3.

    Examples
    --------
    >>> import numpy as np
    >>> from trajopt.lie import hat
    >>> hat([1.0, 2.0, 3.0])
    array([[ 0., -3.,  2.],
           [ 3.,  0., -1.],
           [-2.,  1.,  0.]])
    >>> w, x = np.array([1.0, 2.0, 3.0]), np.array([0.5, -1.0, 2.0])
    >>> bool(np.allclose(hat(w) @ x, np.cross(w, x)))
    True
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

    Reading the skew part makes ``vee`` defined on every 3 x 3 matrix: ``vee(R)`` of a rotation
    by ``t`` about ``a`` is ``sin(t) a``.

    Parameters
    ----------
    W : array_like, shape (..., 3, 3)

    Returns
    -------
    ndarray, shape (..., 3)

    Raises
    ------
    InputError
        If the last two axes are not 3 x 3.

    Examples
    --------
    >>> import numpy as np
    >>> from trajopt.lie import hat, vee
    >>> vee(hat([1.0, 2.0, 3.0]))
    array([1., 2., 3.])
    >>> vee(hat([1.0, 2.0, 3.0]) + np.eye(3))  # the symmetric part is ignored
    array([1., 2., 3.])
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

    ``a = sin(t)/t``, ``b = (1 - cos t)/t^2`` with ``t = |w|``, both by their Taylor series below
    :data:`SMALL_ANGLE` (no 0/0). The exact plant ``R(k+1) = R(k) exp_so3(eps * omega(k))``
    (eq. (20)) uses it, so the attitudes stay on SO(3) to rounding.

    Parameters
    ----------
    w : array_like, shape (..., 3)
        Rotation vectors (axis times angle, rad).

    Returns
    -------
    ndarray, shape (..., 3, 3)
        Rotations: ``R^T R = I``, ``det R = 1``.

    Raises
    ------
    InputError
        If the last axis is not of length 3.

    Examples
    --------
    A quarter turn about z takes x to y, and the result is a rotation:

    >>> import numpy as np
    >>> from trajopt.lie import exp_so3, orthogonality_error
    >>> R = exp_so3([0.0, 0.0, np.pi / 2])
    >>> np.round(R @ [1.0, 0.0, 0.0], 12) + 0.0
    array([0., 1., 0.])
    >>> w = np.random.default_rng(0).normal(size=(100, 3))
    >>> bool(orthogonality_error(exp_so3(w)).max() < 1e-14)
    True
    >>> bool(np.allclose(np.linalg.det(exp_so3(w)), 1.0))
    True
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
    """Rotation angle in [0, pi], ``atan2(|vee(R)|, (tr R - 1) / 2)``.

    The two-argument form stays accurate at 0 and at pi, where ``arccos((tr R - 1) / 2)`` loses
    half the digits.

    Parameters
    ----------
    R : array_like, shape (..., 3, 3)

    Returns
    -------
    ndarray, shape (...)

    Examples
    --------
    >>> from trajopt.lie import exp_so3, rotation_angle
    >>> float(rotation_angle(exp_so3([0.3, 0.0, 0.0])))
    0.3
    >>> float(abs(rotation_angle(exp_so3([0.0, 1e-9, 0.0])) - 1e-9)) < 1e-24
    True
    """
    R = np.asarray(R, dtype=float)
    s = np.linalg.norm(vee(R), axis=-1)  # = sin(theta)
    c = 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0)  # = cos(theta)
    return np.arctan2(s, c)


def log_so3(R: ArrayLike) -> Array:
    """Principal logarithm SO(3) -> R^3 with angle in [0, pi].

    Near 0 uses ``theta / sin(theta)`` by series; near pi reads the axis from the symmetric part
    ``(R + R^T)/2 - cos(theta) I = (1 - cos theta) a a^T`` and its sign from ``vee(R)``, so the
    result stays accurate to machine precision at every angle (the textbook
    ``theta / (2 sin theta) vee(R - R^T)`` divides by nearly zero there). At exactly pi the sign
    is arbitrary (both logs are valid).

    Parameters
    ----------
    R : array_like, shape (..., 3, 3)

    Returns
    -------
    ndarray, shape (..., 3)
        Rotation vectors with ``|w| <= pi`` and ``exp_so3(w) = R``.

    Raises
    ------
    InputError
        If the last two axes are not 3 x 3.

    Examples
    --------
    ``log`` inverts ``exp`` up to a hair below pi:

    >>> import numpy as np
    >>> from trajopt.lie import exp_so3, log_so3
    >>> w = np.array([0.0, 0.6, 0.8]) * (np.pi - 1e-9)
    >>> bool(np.abs(log_so3(exp_so3(w)) - w).max() < 1e-12)
    True
    >>> log_so3(np.eye(3))
    array([0., 0., 0.])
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

    Also the maximiser of ``<M, R>`` over SO(3) (Procrustes): the classical answer to the
    attitude problem that :func:`trajopt.attitude.maximize_alignment` solves by Lemma 1.

    Parameters
    ----------
    M : array_like, shape (..., 3, 3)

    Returns
    -------
    ndarray, shape (..., 3, 3)

    Raises
    ------
    InputError
        If the shape is wrong or ``M`` has non-finite entries.

    Examples
    --------
    A perturbed rotation goes back to a rotation, and a rotation stays put:

    >>> import numpy as np
    >>> from trajopt.lie import exp_so3, orthogonality_error, project_to_so3
    >>> R = exp_so3([0.1, -0.4, 0.3])
    >>> Q = project_to_so3(R + 0.01 * np.random.default_rng(0).normal(size=(3, 3)))
    >>> bool(orthogonality_error(Q) < 1e-14), bool(abs(np.linalg.det(Q) - 1) < 1e-14)
    (True, True)
    >>> bool(np.allclose(project_to_so3(R), R, atol=1e-14))
    True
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

    Raises
    ------
    InputError
        If the last axis is not of length 4 or a quaternion is zero.

    Examples
    --------
    ``(cos(t/2), sin(t/2) a)`` is the rotation by ``t`` about ``a``:

    >>> import numpy as np
    >>> from trajopt.lie import exp_so3, quaternion_to_rotation
    >>> q = [np.cos(0.25), 0.0, 0.0, np.sin(0.25)]
    >>> bool(np.allclose(quaternion_to_rotation(q), exp_so3([0.0, 0.0, 0.5]), atol=1e-15))
    True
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

    Examples
    --------
    >>> import numpy as np
    >>> from trajopt.lie import orthogonality_error, random_rotation
    >>> R = random_rotation(np.random.default_rng(0), 1000)
    >>> R.shape, bool(orthogonality_error(R).max() < 1e-14)
    ((1000, 3, 3), True)
    >>> bool(abs(np.trace(R, axis1=1, axis2=2).mean()) < 0.1)  # Haar: E tr R = 0
    True
    """
    shape = () if size is None else (size,) if isinstance(size, int) else tuple(size)
    return quaternion_to_rotation(rng.standard_normal(shape + (4,)))


def geodesic_distance(R1: ArrayLike, R2: ArrayLike) -> Array:
    """Riemannian distance on SO(3): the angle of ``R1^T R2`` in [0, pi].

    Parameters
    ----------
    R1, R2 : array_like, shape (..., 3, 3)
        Broadcast against each other.

    Returns
    -------
    ndarray, shape (...)

    Raises
    ------
    InputError
        If either is not of shape (..., 3, 3).

    Examples
    --------
    Two rotations about one axis are as far apart as their angles:

    >>> from trajopt.lie import exp_so3, geodesic_distance
    >>> round(float(geodesic_distance(exp_so3([0.0, 0.0, 0.2]), exp_so3([0.0, 0.0, 1.5]))), 12)
    1.3
    """
    R1 = np.asarray(R1, dtype=float)
    R2 = np.asarray(R2, dtype=float)
    if R1.shape[-2:] != (3, 3) or R2.shape[-2:] != (3, 3):
        raise InputError(f"geodesic_distance expects (..., 3, 3) pairs, got {R1.shape}, {R2.shape}")
    return rotation_angle(np.swapaxes(R1, -1, -2) @ R2)


def orthogonality_error(R: ArrayLike) -> Array:
    """``|R^T R - I|_F``: how far a matrix is from O(3) (a reflection scores 0; check ``det``).

    Parameters
    ----------
    R : array_like, shape (..., 3, 3)

    Returns
    -------
    ndarray, shape (...)

    Examples
    --------
    >>> import numpy as np
    >>> from trajopt.lie import orthogonality_error
    >>> float(orthogonality_error(np.eye(3))), round(float(orthogonality_error(2 * np.eye(3))), 6)
    (0.0, 5.196152)
    """
    R = np.asarray(R, dtype=float)
    return np.linalg.norm(np.swapaxes(R, -1, -2) @ R - np.eye(3), axis=(-2, -1))


# --------------------------------------------------------------------------------------------
# SE(3): poses as 4 x 4 homogeneous matrices [[R, t], [0, 1]]
# --------------------------------------------------------------------------------------------


def pose(R: ArrayLike, t: ArrayLike) -> Array:
    """Homogeneous poses ``[[R, t], [0, 1]]``: the map ``x -> R x + t`` as a 4 x 4 matrix.

    Parameters
    ----------
    R : array_like, shape (..., 3, 3)
    t : array_like, shape (..., 3)
        Leading axes broadcast against those of ``R``.

    Returns
    -------
    ndarray, shape (..., 4, 4)

    Raises
    ------
    InputError
        If ``R`` or ``t`` has the wrong trailing shape.

    Examples
    --------
    >>> import numpy as np
    >>> from trajopt.lie import exp_so3, pose
    >>> T = pose(exp_so3([0.0, 0.0, np.pi / 2]), [1.0, 2.0, 3.0])
    >>> np.round(T @ [1.0, 0.0, 0.0, 1.0], 12) + 0.0  # R x + t for x = e_1
    array([1., 3., 3., 1.])
    """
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
    """Group product ``T1 T2`` of poses ``(..., 4, 4)``: first ``T2``, then ``T1``.

    Examples
    --------
    >>> import numpy as np
    >>> from trajopt.lie import se3_compose, se3_exp, se3_inverse
    >>> T = se3_exp([0.1, 0.2, 0.3, 0.4, -0.5, 0.6])
    >>> bool(np.allclose(se3_compose(T, se3_inverse(T)), np.eye(4), atol=1e-15))
    True
    """
    return np.asarray(T1, dtype=float) @ np.asarray(T2, dtype=float)


def se3_inverse(T: ArrayLike) -> Array:
    """Pose inverse ``[[R^T, -R^T t], [0, 1]]`` (exact, no matrix inversion).

    Parameters
    ----------
    T : array_like, shape (..., 4, 4)

    Returns
    -------
    ndarray, shape (..., 4, 4)

    Raises
    ------
    InputError
        If the last two axes are not 4 x 4.

    Examples
    --------
    >>> import numpy as np
    >>> from trajopt.lie import se3_exp, se3_inverse
    >>> T = se3_exp([0.1, 0.2, 0.3, 0.4, -0.5, 0.6])
    >>> bool(np.allclose(se3_inverse(T), np.linalg.inv(T), atol=1e-14))
    True
    """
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
    """Left Jacobian ``V(w) = I + b hat(w) + c hat(w)^2`` of SO(3) (Barfoot eq. 7.77a).

    ``V(w) = sum_k hat(w)^k / (k + 1)!``, with ``b = (1 - cos t)/t^2`` and ``c = (t - sin t)/t^3``
    (series below ``1e-2``, where the closed form cancels). It maps a twist's translational part
    into the pose's translation (:func:`se3_exp`), and is the zero-order-hold factor of the
    position update (``docs/formulation.md`` section 6).

    Parameters
    ----------
    w : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3, 3)

    Raises
    ------
    InputError
        If the last axis is not of length 3.

    Examples
    --------
    ``V`` fixes the rotation axis, and equals ``int_0^1 exp(s hat(w)) ds``:

    >>> import numpy as np
    >>> from trajopt.lie import exp_so3, so3_left_jacobian
    >>> w = np.array([0.3, -1.2, 0.5])
    >>> bool(np.allclose(so3_left_jacobian(w) @ w, w, atol=1e-15))
    True
    >>> s = (np.arange(2000) + 0.5) / 2000  # midpoint rule
    >>> bool(np.allclose(exp_so3(s[:, None] * w).mean(axis=0), so3_left_jacobian(w), atol=1e-6))
    True
    """
    w = np.asarray(w, dtype=float)
    if w.shape[-1:] != (3,):
        raise InputError(f"so3_left_jacobian expects shape (..., 3), got {w.shape}")
    b, c = _left_jacobian_coefficients(np.linalg.norm(w, axis=-1))
    K = hat(w)
    return np.eye(3) + b[..., None, None] * K + c[..., None, None] * (K @ K)


def se3_exp(xi: ArrayLike) -> Array:
    """Exponential map se(3) -> SE(3) of twists ``xi = (rho, phi)``, shape ``(..., 6)``.

    ``exp(xi) = [[exp(phi), V(phi) rho], [0, 1]]`` with ``V`` the left Jacobian of SO(3)
    (:func:`so3_left_jacobian`): the matrix exponential of ``[[hat(phi), rho], [0, 0]]``.

    Parameters
    ----------
    xi : array_like, shape (..., 6)
        Translational part first, rotational part second.

    Returns
    -------
    ndarray, shape (..., 4, 4)

    Raises
    ------
    InputError
        If the last axis is not of length 6.

    Examples
    --------
    >>> import numpy as np
    >>> from scipy.linalg import expm
    >>> from trajopt.lie import hat, se3_exp
    >>> xi = np.array([0.1, 0.2, 0.3, 0.4, -0.5, 0.6])
    >>> X = np.zeros((4, 4))
    >>> X[:3, :3], X[:3, 3] = hat(xi[3:]), xi[:3]
    >>> bool(np.allclose(se3_exp(xi), expm(X), atol=1e-14))
    True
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

    Parameters
    ----------
    T : array_like, shape (..., 4, 4)

    Returns
    -------
    ndarray, shape (..., 6)
        Twists ``(rho, phi)`` with ``|phi| <= pi``.

    Raises
    ------
    InputError
        If the last two axes are not 4 x 4.

    Examples
    --------
    >>> import numpy as np
    >>> from trajopt.lie import se3_exp, se3_log
    >>> xi = np.array([0.1, 0.2, 0.3, 0.4, -0.5, 0.6])
    >>> bool(np.allclose(se3_log(se3_exp(xi)), xi, atol=1e-14))
    True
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


__all__ = [
    "NEAR_PI",
    "SMALL_ANGLE",
    "exp_so3",
    "geodesic_distance",
    "hat",
    "log_so3",
    "orthogonality_error",
    "pose",
    "project_to_so3",
    "quaternion_to_rotation",
    "random_rotation",
    "rotation_angle",
    "se3_compose",
    "se3_exp",
    "se3_inverse",
    "se3_log",
    "so3_left_jacobian",
    "vee",
]
