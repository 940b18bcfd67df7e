"""Obstacles and the discrete control barrier functions (DCBF) of the MPC and the reactive QP.

A robot's base keeps out of every obstacle through a barrier ``h(p) >= 0`` on its planar
position ``p = p_b,xy`` [m]; ``ρ = robot_radius_m + margin_m`` is the robot's keep-out radius:

* partner base (a circle per stage ``c_k``): ``h = ‖p − c_k‖² − (r_robot + r_partner + margin)²``;
* :class:`CircleObstacle` (a vertical cylinder, or a sphere seen from above, conservatively):
  ``h = ‖p − c‖² − (r + ρ)²``;
* :class:`BoxObstacle` (axis-aligned in the plane, half extents ``a``), a smooth superellipse
  that contains the box inflated by ρ: with ``s = (a + ρ) · 2^{1/P}`` and ``d = (p − c) / s``
  (element-wise), ``h = s_x s_y (‖d‖_P² − 1)``, ``P`` = the norm order (even, default 4). The
  P-norm ball through the corners of the rectangle ``|p − c| <= a + ρ`` contains it (at the
  price of ``(2^{1/P} − 1)(a + ρ)`` extra clearance on the faces).

Every ``h`` is convex in ``p``. The DCBF condition between two steps is

    h(x_{k+1}) >= (1 − γ) h(x_k),    γ ∈ (0, 1],

which keeps ``h >= 0`` forward invariant and lets ``h`` decay toward 0 at most geometrically.
The MPC imposes it at every stage of its horizon on the superellipses
(:func:`barrier_values` gives ``h`` and ``∇h`` for the linearisation); the 100 Hz QP imposes it
over one tick, linearised, on circles (a box by its circumscribed circle,
:func:`keep_out_circle`): ``∇h(p)ᵀ v_xy Δt >= −γ h(p)`` (:func:`circle_dcbf_rows`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np


class CircleObstacle(NamedTuple):
    """A vertical cylinder (or a sphere, seen from above) at ``center_xy_m`` (2,) [m] with ``radius_m``."""

    center_xy_m: tuple[float, float] | np.ndarray
    radius_m: float


class BoxObstacle(NamedTuple):
    """An axis-aligned box in the plane: centre (2,) [m] and half extents (2,) [m]."""

    center_xy_m: tuple[float, float] | np.ndarray
    half_extents_m: tuple[float, float] | np.ndarray


Obstacle = CircleObstacle | BoxObstacle


class Barriers(NamedTuple):
    """Barrier slots of one MPC solve (slot 0 = partner, then obstacles; unused slots inactive)."""

    active: np.ndarray  # (n_slot,) bool
    is_box: np.ndarray  # (n_slot,) bool
    centers: np.ndarray  # (N+1, n_slot, 2) [m], per stage
    scale: np.ndarray  # (n_slot, 2) [m]: circle radius in [:, 0]; box superellipse semi-axes s


def barrier_values(p_xy: np.ndarray, barriers: Barriers, norm_order: int) -> tuple[np.ndarray, np.ndarray]:
    """``h`` (n, n_slot) [m²] and ``∇h`` (n, n_slot, 2) [m] at planar positions ``p_xy`` (n, 2).

    Row ``k`` uses ``barriers.centers[k]`` (``n <= N + 1``); inactive slots give ``h = +inf``,
    ``∇h = 0``. Circles: ``h = ‖d‖² − r²``, ``∇h = 2d`` with ``d = p − c``; boxes:
    ``h = s_x s_y (‖e‖_P² − 1)`` with ``e = d / s``, ``∂h/∂p_i = s_x s_y · 2 e_i^{P−1} / ‖e‖_P^{P−2} / s_i``
    (module doc).
    """
    d = p_xy[:, None, :] - barriers.centers[: p_xy.shape[0]]  # (n, n_slot, 2)
    radius = barriers.scale[:, 0]
    h = np.sum(d * d, axis=-1) - radius**2
    grad = 2.0 * d
    if np.any(barriers.is_box):
        b = barriers.is_box
        s = barriers.scale[b]  # (nb, 2)
        e = d[:, b, :] / s  # (n, nb, 2)
        pw = np.sum(e**norm_order, axis=-1)  # Σ e_i^P
        area = s[:, 0] * s[:, 1]
        h[:, b] = area * (pw ** (2.0 / norm_order) - 1.0)  # s_x s_y (‖e‖_P² − 1)
        # ∂‖e‖_P²/∂e_i = 2 e_i^{P−1} / ‖e‖_P^{P−2}, and e = d / s
        denom = np.maximum(pw, 1e-300) ** ((norm_order - 2.0) / norm_order)
        grad[:, b, :] = area[None, :, None] * 2.0 * e ** (norm_order - 1) / denom[..., None] / s
    h[:, ~barriers.active] = np.inf
    grad[:, ~barriers.active, :] = 0.0
    return h, grad


def keep_out_circle(obstacle: Obstacle, rho_m: float) -> tuple[np.ndarray, float]:
    """``(centre (2,) [m], radius [m])`` of the circle a base of keep-out radius ``rho_m`` stays out of.

    A circle of radius ``r`` gives ``r + ρ``; a box of half extents ``a`` its circumscribed circle,
    ``‖a‖ + ρ`` (conservative; the MPC uses the tighter superellipse).
    """
    if isinstance(obstacle, BoxObstacle):
        half = np.asarray(obstacle.half_extents_m, dtype=float)
        return np.asarray(obstacle.center_xy_m, dtype=float), float(np.linalg.norm(half)) + rho_m
    return np.asarray(obstacle.center_xy_m, dtype=float), float(obstacle.radius_m) + rho_m


def circle_dcbf_rows(
    p_xy: np.ndarray, circles: Sequence[tuple[np.ndarray, float]], dt_s: float, gamma: float, big: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One-tick linearised DCBF rows ``l <= C ν <= u`` of the velocity ``ν`` (12,), one per circle.

    For ``h = ‖p − c‖² − r²`` the condition ``h(p + Δt v_xy) >= (1 − γ) h(p)``, linearised at ``p``,
    is ``2 (p − c)ᵀ v_xy Δt >= −γ h``: row ``C = [2 (p − c) Δt, 0 …]``, ``l = min(−γ h, big)``,
    ``u = big`` (``big`` stands for +∞). Returns ``C`` (m, 12), ``l`` (m,), ``u`` (m,).
    """
    m = len(circles)
    C = np.zeros((m, 12))
    lower = np.empty(m)
    for k, (c, r) in enumerate(circles):
        d = p_xy - c
        h = float(d @ d - r * r)
        C[k, :2] = 2.0 * d * dt_s
        lower[k] = min(-gamma * h, big)
    return C, lower, np.full(m, big)
