"""Rotations: Rodrigues vectors and the paper's Euler convention.

The paper (Fu, Quan, Cai, Tables 1 and 3) writes ``R = Rz(phi) . Ry(theta) . Rx(psi)``:
psi about x, theta about y, phi about z, applied to column vectors.
"""

from __future__ import annotations

import math

import numpy as np

from wandcal.calib.checks import check_array


def check_matrix(R, name: str = "R", tol: float = 1e-6) -> np.ndarray:
    """Return ``R`` as a (3, 3) float64 rotation matrix, or raise ValueError.

    A matrix is accepted when ``|R^T R - I| <= tol`` (largest entry) and ``det R > 0``; the message
    follows :mod:`wandcal.calib.checks` (``"R must be a rotation matrix ..., got one with ..."``).
    """
    R = check_array(R, (3, 3), name)
    with np.errstate(all="ignore"):  # entries near 1e308: inf or NaN, refused below
        err = np.abs(R.T @ R - np.eye(3)).max()
        det = np.linalg.det(R)
    if not (err <= tol and det > 0):  # NaN fails too
        raise ValueError(f"{name} must be a rotation matrix (|R^T R - I| <= {tol:g}, det > 0), got one with "
                         f"|R^T R - I| = {err:.2e}, det = {det:.3f}")
    return R


def cross_matrix(v) -> np.ndarray:
    """Skew-symmetric ``[v]x`` with ``[v]x w = v x w``; (..., 3) vectors give (..., 3, 3)."""
    v = np.asarray(v, dtype=np.float64)
    if v.shape == (3,):  # one vector: its nine entries directly
        x, y, z = (float(e) for e in v)
        return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2], out[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    out[..., 1, 0], out[..., 2, 0], out[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return out


def exp_and_left_jacobian(delta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``exp([delta]x)`` and the left Jacobian ``J_l(delta)`` for (n, 3) rotation vectors (``exp([delta +
    d]x) ~ exp([J_l d]x) exp([delta]x)``), series near 0: the updates of the bundle adjustment's
    and the pairs' Jacobians. One vector (3,) gives (3, 3) each, computed in Python floats (a
    pair's rotation, evaluated once per cost evaluation, where the batched form's array set-up
    costs more than its arithmetic; the same to rounding)."""
    if np.shape(delta) == (3,):
        return _exp_and_left_jacobian_one(delta)
    th = np.linalg.norm(delta, axis=1)
    K = cross_matrix(delta)
    K2 = K @ K
    small = th < 1e-5
    ts = np.where(small, 1.0, th)
    a = np.where(small, 1.0 - th**2 / 6.0, np.sin(ts) / ts)  # sin t / t
    b = np.where(small, 0.5 - th**2 / 24.0, (1.0 - np.cos(ts)) / ts**2)  # (1 - cos t) / t^2
    c = np.where(small, 1.0 / 6.0 - th**2 / 120.0, (ts - np.sin(ts)) / ts**3)  # (t - sin t) / t^3
    eye = np.eye(3)
    R = eye + a[:, None, None] * K + b[:, None, None] * K2
    Jl = eye + b[:, None, None] * K + c[:, None, None] * K2
    return R, Jl


def _exp_and_left_jacobian_one(rvec) -> tuple[np.ndarray, np.ndarray]:
    """:func:`exp_and_left_jacobian` of one rotation vector (3,), the same series below 1e-5 rad."""
    x, y, z = (float(e) for e in rvec)
    th2 = x * x + y * y + z * z
    th = math.sqrt(th2)
    if th < 1e-5:
        a, b, c = 1.0 - th2 / 6.0, 0.5 - th2 / 24.0, 1.0 / 6.0 - th2 / 120.0
    else:
        sin_t = math.sin(th)
        a, b, c = sin_t / th, (1.0 - math.cos(th)) / th2, (th - sin_t) / (th2 * th)
    xy, xz, yz = x * y, x * z, y * z
    k00, k11, k22 = -(y * y + z * z), -(x * x + z * z), -(x * x + y * y)  # [r]x^2 = r r^T - |r|^2 I

    def series(p: float, q: float) -> np.ndarray:  # I + p [r]x + q [r]x^2
        return np.array([[1.0 + q * k00, q * xy - p * z, q * xz + p * y],
                         [q * xy + p * z, 1.0 + q * k11, q * yz - p * x],
                         [q * xz - p * y, q * yz + p * x, 1.0 + q * k22]])

    return series(a, b), series(b, c)


def matrix_from_rotvec(rvec) -> np.ndarray:
    """Rotation matrix from a Rodrigues vector (axis * angle in radians)."""
    r = check_array(rvec, (3,), "rvec")
    theta = float(np.linalg.norm(r))
    K = cross_matrix(r)
    if theta < 1e-8:
        # second-order series: R = I + K + K^2/2, exact to O(theta^3)
        return np.eye(3) + K + 0.5 * (K @ K)
    return np.eye(3) + (np.sin(theta) / theta) * K + ((1.0 - np.cos(theta)) / theta**2) * (K @ K)


def rotvec_from_matrix(R) -> np.ndarray:
    """Rodrigues vector of a rotation matrix, angle in [0, pi].

    The angle is ``atan2(|w| / 2, (tr R - 1) / 2)`` with ``w`` the axial vector of ``R - R^T``
    (accurate at every angle, unlike ``arccos`` of the trace); near pi, where ``w`` vanishes, the
    axis is read from the symmetric part ``(R + R^T) / 2 = cos(t) I + (1 - cos(t)) a a^T``.
    """
    R = check_matrix(R)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    sin_t = 0.5 * np.linalg.norm(w)
    cos_t = 0.5 * (np.trace(R) - 1.0)
    theta = float(np.arctan2(sin_t, cos_t))
    if theta < 1e-6:
        return 0.5 * w  # theta / sin(theta) = 1 + O(theta^2)
    if theta < np.pi - 1e-3:
        return w * (theta / (2.0 * sin_t))
    S = 0.5 * (R + R.T)
    aaT = (S - cos_t * np.eye(3)) / (1.0 - cos_t)
    k = int(np.argmax(np.diag(aaT)))
    axis = aaT[:, k] / np.sqrt(aaT[k, k])
    axis /= np.linalg.norm(axis)
    if axis @ w < 0:
        axis = -axis
    return axis * theta


def matrix_from_euler_paper(psi: float, theta: float, phi: float) -> np.ndarray:
    """``R = Rz(phi) Ry(theta) Rx(psi)``, angles in radians (the paper's Table 1 convention)."""
    cx, sx = np.cos(psi), np.sin(psi)
    cy, sy = np.cos(theta), np.sin(theta)
    cz, sz = np.cos(phi), np.sin(phi)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def euler_paper_from_matrix(R) -> np.ndarray:
    """``(psi, theta, phi)`` in radians with ``R = Rz(phi) Ry(theta) Rx(psi)``, theta in [-pi/2, pi/2]."""
    R = check_matrix(R)
    theta = np.arcsin(np.clip(-R[2, 0], -1.0, 1.0))
    psi = np.arctan2(R[2, 1], R[2, 2])
    phi = np.arctan2(R[1, 0], R[0, 0])
    return np.array([psi, theta, phi])


def rotation_angle_deg(R_a, R_b) -> float:
    """Angle in degrees of the rotation ``R_a^T R_b`` (0 when equal).

    ``atan2(sin, cos)`` with the sine from the antisymmetric part of ``D = R_a^T R_b`` and the
    cosine from its trace: accurate to rounding at every angle, where ``arccos`` of the trace
    alone resolves nothing below about 1e-6 degrees (1.2e-6 deg measured for rotations equal to
    1e-15).
    """
    D = np.asarray(R_a, dtype=np.float64).T @ np.asarray(R_b, dtype=np.float64)
    sine = 0.5 * math.hypot(D[2, 1] - D[1, 2], D[0, 2] - D[2, 0], D[1, 0] - D[0, 1])
    return math.degrees(math.atan2(sine, 0.5 * (np.trace(D) - 1.0)))
