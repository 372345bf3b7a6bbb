"""Ferrari–Canny L1 grasp quality for 2-D hard contacts with friction (SPEC §5).

Each contact ``c`` with inward unit normal ``n`` contributes the two edges of its
friction cone as wrenches ``w± = (f±_x, f±_y, τ±)`` with ``f± = n ± mu·t``,
``t = (-n_y, n_x)`` and ``τ± = ((c - z) × f±) / ρ``. The quality ``Q`` is the
radius of the largest origin-centred ball inside the convex hull of the ``2m``
wrenches when the origin is strictly inside it, and 0 otherwise.

Everything here is vectorised over a batch of ``B`` grasps:

* ``K = 4`` wrenches (two contacts) use a closed form: the hull is a
  tetrahedron and ``Q`` is the distance from the origin to its nearest face.
* Any ``K >= 4`` can use the general path, which tries every triplet of
  wrenches as a candidate facet plane.

Tolerances
----------
Both paths use one relative tolerance ``rtol`` (default :data:`DEFAULT_RTOL`),
scaled per grasp by ``scale = max_k |w_k|``, so ``tol = rtol · scale`` is a
distance in wrench space. Rounding in the plane tests is about ``1e-15 · scale``;
the default leaves three orders of magnitude of margin above that while keeping
the answer within ``1e-12 · scale`` of the exact hull (see the two private
functions for why that bound holds).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from itertools import combinations
from typing import Literal

import numpy as np
import numpy.typing as npt

from graspbandit.workers.errors import ValidationError
from graspbandit.workers.observations import as_finite_array

__all__ = [
    "DEFAULT_RTOL",
    "Method",
    "contact_wrenches",
    "ferrari_canny",
    "ferrari_canny_from_wrenches",
    "quality_upper_bound",
]

DEFAULT_RTOL = 1e-12
"""Relative tolerance of the hull tests, in units of the largest wrench norm."""

Method = Literal["auto", "closed_form", "general"]
"""``"closed_form"`` needs exactly 4 wrenches; ``"auto"`` uses it when it applies."""

# Deviation from |n| = 1 that is still accepted as a unit normal: the contact
# model produces n = -g/|g|, so anything larger is a caller bug, not rounding.
_UNIT_NORMAL_ATOL = 1e-6

# A 3-vector of (...)-shaped components: a (3, ...) array or a triple of arrays.
_Vector = np.ndarray | tuple[np.ndarray, np.ndarray, np.ndarray]

# Grasps per block of the hull kernels: small enough for a block's temporaries
# to stay in cache, large enough to amortise the per-call overhead of numpy.
_BLOCK = 4096


def quality_upper_bound(friction: float) -> float:
    """A-priori upper bound ``sqrt(1 + mu²)`` of the quality (SPEC §5).

    Every wrench has a force part of norm ``sqrt(1 + mu²)``, so the hull's
    projection onto the force plane lies in a disk of that radius and so does
    any ball inside the hull.

    Parameters
    ----------
    friction : float
        Friction coefficient ``mu >= 0``.

    Returns
    -------
    float
    """
    mu = _nonnegative_scalar(friction, "friction")
    return float(np.sqrt(1.0 + mu * mu))


def contact_wrenches(
    contacts: npt.ArrayLike,
    normals: npt.ArrayLike,
    center_of_mass: npt.ArrayLike,
    torque_scale: npt.ArrayLike,
    friction: npt.ArrayLike,
) -> np.ndarray:
    """Friction-cone edge wrenches of a batch of grasps.

    Parameters
    ----------
    contacts : array_like of shape (B, m, 2)
        Contact points ``c``, metres.
    normals : array_like of shape (B, m, 2)
        Inward unit normals ``n`` at the contacts.
    center_of_mass : array_like of shape (2,) or (B, 2)
        Centre of mass ``z``, metres.
    torque_scale : float or array_like of shape (B,)
        Torque scale ``ρ > 0``, metres.
    friction : float or array_like of shape (B,)
        Friction coefficient ``mu >= 0``.

    Returns
    -------
    ndarray of shape (B, 2m, 3)
        Rows ``2j`` and ``2j + 1`` are ``w+`` and ``w-`` of contact ``j``;
        columns are ``(f_x, f_y, τ)``.

    Raises
    ------
    ValidationError
        On wrong shapes, non-finite values, non-unit normals, ``mu < 0`` or
        ``ρ <= 0``.
    """
    c, n = _contacts_and_normals(contacts, normals)
    z, rho, mu = _grasp_parameters(center_of_mass, torque_scale, friction, c.shape[0])
    w = _wrench_components(*_validated_components(c, n), z, rho, mu)
    return np.ascontiguousarray(np.moveaxis(w, -1, 0))


def ferrari_canny_from_wrenches(
    wrenches: npt.ArrayLike, *, method: Method = "auto", rtol: float = DEFAULT_RTOL
) -> np.ndarray:
    """Radius of the largest origin-centred ball inside the hull of each wrench set.

    Parameters
    ----------
    wrenches : array_like of shape (B, K, 3)
        ``K`` wrenches per grasp. With ``K < 4`` the hull has no interior and
        the quality is 0.
    method : {"auto", "closed_form", "general"}
        ``"closed_form"`` (tetrahedron, ``K == 4`` only), ``"general"``
        (facet enumeration, any ``K``) or ``"auto"`` (closed form when ``K == 4``).
    rtol : float
        Relative tolerance of the hull tests (see the module docstring).

    Returns
    -------
    ndarray of shape (B,)
        ``Q >= 0``; 0 when the origin is not strictly inside the hull or the
        hull is degenerate (flat, collinear, or thinner than ``rtol · scale``).

    Raises
    ------
    ValidationError
        On a wrong shape, a non-finite wrench, an unknown method, or
        ``"closed_form"`` with ``K != 4``.
    """
    w = as_finite_array(wrenches, "wrenches", ndim=3)
    if w.shape[2] != 3:
        raise ValidationError("wrenches", f"must have shape (B, K, 3), got {w.shape}")
    tol_rel = _check_method(method, rtol, w.shape[1])
    return _hull_quality(np.ascontiguousarray(np.moveaxis(w, 0, -1)), method, tol_rel)


def ferrari_canny(
    contacts: npt.ArrayLike,
    normals: npt.ArrayLike,
    valid: npt.ArrayLike,
    center_of_mass: npt.ArrayLike,
    torque_scale: npt.ArrayLike,
    friction: npt.ArrayLike,
    *,
    method: Method = "auto",
    rtol: float = DEFAULT_RTOL,
) -> np.ndarray:
    """Ferrari–Canny L1 quality of a batch of grasps (SPEC §5).

    Parameters
    ----------
    contacts : array_like of shape (B, m, 2)
        Contact points, metres; entries where ``valid`` is false are ignored
        and may hold anything, NaN included.
    normals : array_like of shape (B, m, 2)
        Inward unit normals; same rule for invalid entries.
    valid : array_like of bool, shape (B, m)
        Whether each line of action made contact. A grasp with any missing
        contact has quality 0.
    center_of_mass : array_like of shape (2,) or (B, 2)
        Centre of mass, metres.
    torque_scale : float or array_like of shape (B,)
        Torque scale ``ρ > 0``, metres.
    friction : float or array_like of shape (B,)
        Friction coefficient ``mu >= 0``.
    method : {"auto", "closed_form", "general"}
        As in :func:`ferrari_canny_from_wrenches`; ``"auto"`` uses the closed
        form for ``m == 2``.
    rtol : float
        Relative tolerance of the hull tests (see the module docstring).

    Returns
    -------
    ndarray of shape (B,)
        Quality in ``[0, sqrt(1 + mu²)]``.

    Raises
    ------
    ValidationError
        On wrong shapes, ``m < 2``, non-finite or non-unit data in a valid
        contact, ``mu < 0`` or ``ρ <= 0``.
    """
    c, n = _contacts_and_normals(contacts, normals)
    batch, m = c.shape[:2]
    if m < 2:
        raise ValidationError("contacts", f"a grasp needs m >= 2 contacts, got {m}")
    ok = np.asarray(valid)
    if ok.shape != (batch, m):
        raise ValidationError("valid", f"must have shape {(batch, m)}, got {ok.shape}")
    if ok.dtype != bool:
        raise ValidationError("valid", f"must be a boolean array, got dtype {ok.dtype}")
    z, rho, mu = _grasp_parameters(center_of_mass, torque_scale, friction, batch)
    tol_rel = _check_method(method, rtol, 2 * m)

    # Column by column: numpy's boolean reduction over a short last axis costs
    # twenty times more than m elementwise ands.
    full = ok[:, 0].copy()
    for j in range(1, m):
        full &= ok[:, j]
    if full.all():
        return _grasp_quality(*_validated_components(c, n), z, rho, mu, method, tol_rel)
    # Grasps with a missing contact are dropped before any arithmetic, so their
    # garbage can neither propagate NaN nor raise floating-point warnings.
    quality = np.zeros(batch)
    quality[full] = _grasp_quality(
        *_validated_components(c[full], n[full]), z[full], rho[full], mu[full], method, tol_rel
    )
    return quality


# --------------------------------------------------------------------------- hulls


def _hull_quality(p: np.ndarray, method: Method, rtol: float) -> np.ndarray:
    """Quality of validated wrenches laid out as (K, 3, B); returns (B,)."""
    k, _, batch = p.shape
    if k < 4:
        return np.zeros(batch)
    kernel = _kernel(method, k)
    quality = np.empty(batch)
    for block in _blocks(batch):
        quality[block] = kernel(p[..., block], rtol)
    return quality


def _grasp_quality(
    c: np.ndarray,
    n: np.ndarray,
    z: np.ndarray,
    rho: np.ndarray,
    mu: np.ndarray,
    method: Method,
    rtol: float,
) -> np.ndarray:
    """Quality of validated grasps: (2, m, B) c and n, (B, 2) z, (B,) ρ and mu → (B,)."""
    _, m, batch = c.shape
    kernel = _kernel(method, 2 * m)
    quality = np.empty(batch)
    for block in _blocks(batch):
        w = _wrench_components(c[..., block], n[..., block], z[block], rho[block], mu[block])
        quality[block] = kernel(w, rtol)
    return quality


def _kernel(method: Method, k: int) -> Callable[[np.ndarray, float], np.ndarray]:
    return _quality_general if method == "general" or k != 4 else _quality_tetrahedron


def _blocks(batch: int) -> Iterator[slice]:
    """Cut the batch into blocks of :data:`_BLOCK` grasps.

    The kernels make a few dozen temporaries per grasp; a block's worth stays
    in cache, where one (B,)-sized temporary per step would stream through
    memory. Together with the batch-last layout (every wrench component one
    contiguous row) this halves the time per grasp.
    """
    for start in range(0, batch, _BLOCK):
        yield slice(start, start + _BLOCK)


def _quality_tetrahedron(p: np.ndarray, rtol: float) -> np.ndarray:
    """Closed form for ``K = 4``: (4, 3, B) vertices → (B,).

    With ``D_i`` the determinant of the tetrahedron whose vertex ``P_i`` is
    replaced by the origin, ``det = ΣD_i = 6V`` (signed) and ``D_i/det`` is the
    origin's barycentric coordinate; the origin is inside iff all four share
    the sign of ``det``, and its distance to face ``i`` is
    ``sign(det)·D_i/|n_i|`` with ``n_i`` the face's area vector (``|n_i| = 2A_i``).
    Each ``D_i`` is a triple product of three vertices and each ``n_i`` a sum
    of three of the six pairwise cross products, so nothing is computed twice.

    A tetrahedron of inradius ``r = 3V/ΣA_i = |det|/Σ|n_i|`` holds no ball
    larger than ``r``, so calling it degenerate when ``r <= rtol·scale``
    changes ``Q`` by at most that much, and keeps every divisor away from 0.
    """
    p0, p1, p2, p3 = p
    c01, c02, c03 = _cross(p0, p1), _cross(p0, p2), _cross(p0, p3)
    c12, c13, c23 = _cross(p1, p2), _cross(p1, p3), _cross(p2, p3)
    numerators = np.stack([_dot(p1, c23), -_dot(p0, c23), _dot(p0, c13), -_dot(p0, c12)])  # (4, B)
    det = numerators.sum(axis=0)  # (B,)
    # Area vector of face i, e.g. (P2 - P1) x (P3 - P1) = c12 + c23 - c13 for face 0.
    area2 = np.sqrt(
        np.stack(
            [
                _norm2(
                    c12[0] + c23[0] - c13[0], c12[1] + c23[1] - c13[1], c12[2] + c23[2] - c13[2]
                ),
                _norm2(
                    c02[0] + c23[0] - c03[0], c02[1] + c23[1] - c03[1], c02[2] + c23[2] - c03[2]
                ),
                _norm2(
                    c01[0] + c13[0] - c03[0], c01[1] + c13[1] - c03[1], c01[2] + c13[2] - c03[2]
                ),
                _norm2(
                    c01[0] + c12[0] - c02[0], c01[1] + c12[1] - c02[1], c01[2] + c12[2] - c02[2]
                ),
            ]
        )
    )  # (4, B)
    scale = np.sqrt(_norm2(p[:, 0], p[:, 1], p[:, 2]).max(axis=0))  # (B,)
    solid = np.abs(det) > rtol * scale * area2.sum(axis=0)
    distance = np.sign(det) * numerators / np.where(solid, area2, 1.0)  # (4, B), inward-positive
    return np.where(solid, np.maximum(distance.min(axis=0), 0.0), 0.0)


def _quality_general(p: np.ndarray, rtol: float) -> np.ndarray:
    """Facet enumeration for any ``K >= 4``: (K, 3, B) wrenches → (B,).

    Every triplet spans a candidate plane; it is kept, with the inward
    orientation, when all ``K`` wrenches lie on one side of it within
    ``tol = rtol·scale``. Each kept plane supports the hull up to ``tol``, so
    the origin is at least ``Q - tol`` from it; every facet of the hull is
    spanned by some triplet of its vertices and is kept. Hence
    ``max(0, min distance)`` is ``Q`` within ``tol``. A hull flat within
    ``tol`` keeps its plane in both orientations, whose distances have opposite
    signs, so it scores 0, as it should; so does a set with no plane at all
    (every triplet collinear).

    The loop runs over the ``K choose 3`` triplets, never over the batch.
    """
    k, _, batch = p.shape
    tol = rtol * np.sqrt(_norm2(p[:, 0], p[:, 1], p[:, 2]).max(axis=0))  # (B,)
    # A noisy normal from a nearly collinear triplet is harmless, because the
    # side test below judges the plane as it is; only normals too short to
    # normalise at full precision are skipped.
    shortest = np.finfo(float).tiny / np.finfo(float).eps
    nearest = np.full(batch, np.inf)
    for i, j, l in combinations(range(k), 3):
        normal = np.stack(_cross(p[j] - p[i], p[l] - p[i]))  # (3, B)
        length = np.sqrt(_norm2(*normal))
        plane = length > shortest
        normal /= np.where(plane, length, 1.0)
        offset = _dot(normal, p[i])  # (B,): the plane is normal·w = offset
        side = np.einsum("kdb,db->kb", p, normal) - offset  # (K, B)
        above = plane & (side >= -tol).all(axis=0)
        below = plane & (side <= tol).all(axis=0)
        # The origin's height over the plane is -offset; inward is +normal when the hull is above.
        nearest = np.minimum(nearest, np.where(above, -offset, np.inf))
        nearest = np.minimum(nearest, np.where(below, offset, np.inf))
    return np.where(np.isfinite(nearest), np.maximum(nearest, 0.0), 0.0)


def _cross(u: _Vector, v: _Vector) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Components of ``u x v`` for (3, ...) arrays."""
    # Component form: np.cross moves axes and copies, which shows on the hot path.
    return u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]


def _dot(u: _Vector, v: _Vector) -> np.ndarray:
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


def _norm2(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    return x * x + y * y + z * z


# ------------------------------------------------------------------------ wrenches


def _wrench_components(
    c: np.ndarray, n: np.ndarray, z: np.ndarray, rho: np.ndarray, mu: np.ndarray
) -> np.ndarray:
    """Wrenches of validated grasps, laid out as (2m, 3, B).

    Parameters
    ----------
    c, n : ndarray of shape (2, m, B)
        Contacts and unit normals, component-major (see :func:`_validated_components`).
    z : ndarray of shape (B, 2)
    rho, mu : ndarray of shape (B,)
    """
    _, m, batch = c.shape
    arm_x, arm_y = c[0] - z[:, 0], c[1] - z[:, 1]  # (m, B)
    # f± = n ± mu·t with t = (-n_y, n_x).
    mu_nx, mu_ny = mu * n[0], mu * n[1]
    wrenches = np.empty((m, 2, 3, batch))
    wrenches[:, 0, 0], wrenches[:, 0, 1] = n[0] - mu_ny, n[1] + mu_nx
    wrenches[:, 1, 0], wrenches[:, 1, 1] = n[0] + mu_ny, n[1] - mu_nx
    wrenches[:, :, 2] = (
        arm_x[:, None] * wrenches[:, :, 1] - arm_y[:, None] * wrenches[:, :, 0]
    ) / rho
    return wrenches.reshape(2 * m, 3, batch)


# ---------------------------------------------------------------------- validation


def _contacts_and_normals(
    contacts: npt.ArrayLike, normals: npt.ArrayLike
) -> tuple[np.ndarray, np.ndarray]:
    """Shape-check contacts and normals, both (B, m, 2); values are not inspected."""
    arrays = []
    for value, field in ((contacts, "contacts"), (normals, "normals")):
        try:
            arr = np.asarray(value, dtype=float)
        except (ValueError, TypeError) as exc:
            raise ValidationError(field, f"must be a rectangular numeric array ({exc})") from None
        if arr.ndim != 3 or arr.shape[2] != 2:
            raise ValidationError(field, f"must have shape (B, m, 2), got {arr.shape}")
        arrays.append(arr)
    c, n = arrays
    if n.shape != c.shape:
        raise ValidationError("normals", f"must match contacts {c.shape}, got {n.shape}")
    return c, n


def _validated_components(c: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(B, m, 2) contacts and normals → (2, m, B) copies, checked finite and unit.

    The batch goes last so that every later elementwise step runs over
    contiguous rows.
    """
    c_t = as_finite_array(c.transpose(2, 1, 0), "contacts").copy()
    n_t = as_finite_array(n.transpose(2, 1, 0), "normals").copy()
    if n_t.size and np.abs(n_t[0] * n_t[0] + n_t[1] * n_t[1] - 1.0).max() > _UNIT_NORMAL_ATOL:
        raise ValidationError("normals", "must be unit vectors")
    return c_t, n_t


def _grasp_parameters(
    center_of_mass: npt.ArrayLike, torque_scale: npt.ArrayLike, friction: npt.ArrayLike, batch: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Broadcast z to (B, 2) and ρ, mu to (B,), rejecting out-of-range values."""
    z = as_finite_array(center_of_mass, "center_of_mass")
    if z.shape not in ((2,), (batch, 2)):
        raise ValidationError(
            "center_of_mass", f"must have shape (2,) or ({batch}, 2), got {z.shape}"
        )
    rho = _per_grasp(torque_scale, "torque_scale", batch)
    if np.any(rho <= 0):
        raise ValidationError("torque_scale", "must be positive")
    mu = _per_grasp(friction, "friction", batch)
    if np.any(mu < 0):
        raise ValidationError("friction", "must be non-negative")
    return np.broadcast_to(z, (batch, 2)), rho, mu


def _per_grasp(value: npt.ArrayLike, field: str, batch: int) -> np.ndarray:
    arr = as_finite_array(value, field)
    if arr.shape not in ((), (batch,)):
        raise ValidationError(field, f"must be a scalar or have shape ({batch},), got {arr.shape}")
    return np.broadcast_to(arr, (batch,))


def _check_method(method: str, rtol: float, k: int) -> float:
    """Validate ``method`` for ``k`` wrenches per grasp; returns ``rtol`` as a float."""
    if method not in ("auto", "closed_form", "general"):
        raise ValidationError(
            "method", f"must be 'auto', 'closed_form' or 'general', got {method!r}"
        )
    if method == "closed_form" and k != 4:
        raise ValidationError("method", f"'closed_form' needs exactly 4 wrenches, got {k}")
    return _nonnegative_scalar(rtol, "rtol")


def _nonnegative_scalar(value: float, field: str) -> float:
    arr = as_finite_array(value, field, ndim=0)
    if float(arr) < 0:
        raise ValidationError(field, f"must be non-negative, got {float(arr)}")
    return float(arr)
