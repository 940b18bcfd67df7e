"""Cooperative admittance: yield to the internal (squeezing / stretching / twisting) wrench.

When both grippers hold one rigid object (DESIGN.md, low level, step 3), the stacked wrist
wrenches ``f_c = [f_c1; f_c2]`` (12,) split into the part that moves the object,
``G⁺G f_c``, and the internal part that only loads it,

    f_int = (I - G⁺ G) f_c,        G = [G_1  G_2] (6 x 12),  G_i = [[I, 0], [S(r_i), I]],

with ``r_i`` [m] (world) the vector from the object frame's origin to grasp point ``i``.
``G_i`` maps a wrench ``[f; τ]`` at grasp point ``i`` (torque about that point) to the same
wrench about the object origin: ``[f; τ + r_i × f]``.

Sign convention (this module's inputs): ``f_c,i`` is the wrench **the object exerts on
gripper i**, measured at the wrist after gravity compensation, in world axes, ``[force;
torque]`` with the torque about the grasp point. An arm then *complies* by moving along the
internal wrench it feels:

    Δẋ_adm,i = K_d⁻¹ (f_int,i - f_int,des,i)     (6,) twist [v; ω] in m/s, rad/s

e.g. two arms squeezing a rod are each pushed away from the object by it, so each moves away
and the squeeze drops. DESIGN.md writes the same law as ``K_d⁻¹ (f_int,des - f_int)`` for the
wrench the grippers exert on the object (``= -f_c`` here): the two agree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hclm_lerobot.errors import ConfigError, GeometryError
from hclm_lerobot.geometry.se3 import as_finite_array, check_rotation_matrix
from hclm_lerobot.geometry.transform import skew

__all__ = [
    "WRENCH_DIM",
    "N_ARMS",
    "STANDARD_GRAVITY_M_S2",
    "grasp_matrix",
    "internal_projector",
    "internal_wrench",
    "shift_wrench_reference",
    "gravity_compensated_wrench",
    "AdmittanceConfig",
    "CooperativeAdmittance",
]

WRENCH_DIM = 6
"""Length of a wrench ``[f (3) N; τ (3) N·m]`` or a twist ``[v (3) m/s; ω (3) rad/s]``."""

N_ARMS = 2
"""Cooperating arms (one per Go2 + ARX5 robot)."""

STANDARD_GRAVITY_M_S2 = 9.81
"""Magnitude of gravity [m/s²]; it points along world -z."""

# Defaults of AdmittanceConfig: project choices (the paper gives no figures). A 20 N internal
# force error yields 0.1 m/s; a 2 N·m torque error 0.1 rad/s.
DEFAULT_DAMPING_N_S_PER_M = 200.0
DEFAULT_DAMPING_NM_S_PER_RAD = 20.0
DEFAULT_MAX_SPEED_M_S = 0.2
DEFAULT_MAX_RATE_RAD_S = 0.5


# --------------------------------------------------------------------------- grasp matrix


def grasp_matrix(r_list) -> np.ndarray:
    """``G = [G_1 ... G_k]`` (6, 6k), ``G_i = [[I₃, 0], [S(r_i), I₃]]``.

    r_list: (k, 3) [m], world-frame vectors from the object origin to each grasp point, k >= 1.
    ``G @ [w_1; ...; w_k]`` is the net wrench about the object origin of wrenches
    ``w_i = [f_i; τ_i]`` applied at the grasp points (torques about those points).
    Each ``G_i`` is invertible, so ``rank G = 6`` for any grasp.
    """
    r = as_finite_array(r_list, "r_list", (3,))
    if r.ndim != 2 or r.shape[0] < 1:
        raise GeometryError(f"r_list must have shape (k, 3) with k >= 1, got {r.shape}")
    k = r.shape[0]
    G = np.zeros((WRENCH_DIM, WRENCH_DIM * k))
    eye = np.eye(3)
    S = skew(r)  # (k, 3, 3)
    for i in range(k):
        c = WRENCH_DIM * i
        G[:3, c : c + 3] = eye
        G[3:, c : c + 3] = S[i]
        G[3:, c + 3 : c + 6] = eye
    return G


def _check_grasp_matrix(G) -> np.ndarray:
    try:
        a = np.asarray(G, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise GeometryError(f"G must be a numeric (6, 6k) array, got {type(G).__name__}") from exc
    if a.ndim != 2 or a.shape[0] != WRENCH_DIM or a.shape[1] % WRENCH_DIM or a.shape[1] == 0:
        raise GeometryError(f"G must have shape (6, 6k) with k >= 1, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise GeometryError("G contains non-finite values (nan or inf)")
    return a


def internal_projector(G) -> np.ndarray:
    """``P = I - G⁺ G`` (6k, 6k): orthogonal projector onto the null space of G (internal wrenches)."""
    a = _check_grasp_matrix(G)
    return np.eye(a.shape[1]) - np.linalg.pinv(a) @ a


def internal_wrench(G, f_c) -> np.ndarray:
    """``f_int = (I - G⁺ G) f_c``; G (6, 6k), f_c (..., 6k) stacked ``[f_1; τ_1; ...]`` -> (..., 6k).

    The internal part produces no net wrench on the object (``G f_int = 0``) and is linear in
    ``f_c``, so it does not depend on which side's sign convention f_c uses.
    """
    P = internal_projector(G)
    f = as_finite_array(f_c, "f_c", (P.shape[0],))
    return f @ P.T


def shift_wrench_reference(wrench, from_point, to_point) -> np.ndarray:
    """Same wrench with its torque taken about ``to_point``: ``τ_to = τ_from + (p_from - p_to) × f``.

    wrench (..., 6) ``[f; τ]``, points (..., 3) [m], all in one frame (e.g. sensor origin ->
    grasp point before :meth:`CooperativeAdmittance.update`).
    """
    w = as_finite_array(wrench, "wrench", (WRENCH_DIM,))
    a = as_finite_array(from_point, "from_point", (3,))
    b = as_finite_array(to_point, "to_point", (3,))
    f = w[..., :3]
    tau = w[..., 3:] + np.cross(a - b, f)
    f, tau = np.broadcast_arrays(f, tau)
    return np.concatenate([f, tau], axis=-1)


# --------------------------------------------------------------------------- wrist wrench


def gravity_compensated_wrench(
    raw_force_sensor_frame,
    raw_torque_sensor_frame,
    R_world_sensor,
    payload_mass_kg: float,
    payload_com_sensor_m,
    gravity: float = STANDARD_GRAVITY_M_S2,
) -> np.ndarray:
    """World-frame wrench (6,) ``[F_obj; τ_obj]`` the object exerts on the gripper.

    The sensor reads what the tool side (gripper of mass m, CoM ``c`` in the sensor frame,
    hanging below it) exerts on the arm: the object's wrench plus the gripper's weight
    ``m g⃗``, ``g⃗ = (0, 0, -gravity)`` (world). So, with ``R = R_world_sensor``:

        F_obj = R F_raw - m g⃗
        τ_obj = R τ_raw - (R c) × (m g⃗)      (torques about the sensor origin)

    raw force [N] and torque [N·m] (3,) in the sensor frame; R (3, 3); m >= 0 [kg]; c (3,) [m].
    """
    F = as_finite_array(raw_force_sensor_frame, "raw_force_sensor_frame", (3,))
    tau = as_finite_array(raw_torque_sensor_frame, "raw_torque_sensor_frame", (3,))
    c = as_finite_array(payload_com_sensor_m, "payload_com_sensor_m", (3,))
    R = check_rotation_matrix(R_world_sensor, name="R_world_sensor")
    if F.shape != (3,) or tau.shape != (3,) or c.shape != (3,) or R.shape != (3, 3):
        raise GeometryError("gravity_compensated_wrench takes one sensor reading: (3,), (3,), (3, 3), (3,)")
    if not (math.isfinite(payload_mass_kg) and payload_mass_kg >= 0.0):
        raise GeometryError(f"{payload_mass_kg=} must be finite and >= 0")
    if not (math.isfinite(gravity) and gravity >= 0.0):
        raise GeometryError(f"{gravity=} must be finite and >= 0 (its magnitude; it points along -z)")
    weight = np.array([0.0, 0.0, -payload_mass_kg * gravity])  # m g⃗ [N], world
    f_obj = R @ F - weight
    tau_obj = R @ tau - np.cross(R @ c, weight)
    return np.concatenate([f_obj, tau_obj])


# --------------------------------------------------------------------------- admittance


def _as_wrench_pair(x, name: str) -> tuple[float, ...]:
    try:
        a = np.asarray(x, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{name} must be {N_ARMS * WRENCH_DIM} numbers, got {x!r}") from exc
    if a.shape != (N_ARMS * WRENCH_DIM,) or not np.all(np.isfinite(a)):
        raise ConfigError(
            f"{name} must be {N_ARMS * WRENCH_DIM} finite numbers [f1; τ1; f2; τ2] (or shape (2, 6)), "
            f"got shape {np.shape(x)}"
        )
    return tuple(float(v) for v in a)


@dataclass(frozen=True)
class AdmittanceConfig:
    """Cooperative admittance gains and limits.

    ``K_d = diag(d_t I₃, d_r I₃)`` per arm; the yield twist's linear and angular parts are
    clipped in norm to ``max_speed_m_s`` and ``max_rate_rad_s`` (direction kept).
    ``f_int_des`` (12,) is the desired internal wrench in the module's sign convention
    (object on gripper, world, ``[f1; τ1; f2; τ2]``); only its internal part is used.
    """

    damping_n_s_per_m: float = DEFAULT_DAMPING_N_S_PER_M
    damping_nm_s_per_rad: float = DEFAULT_DAMPING_NM_S_PER_RAD
    max_speed_m_s: float = DEFAULT_MAX_SPEED_M_S
    max_rate_rad_s: float = DEFAULT_MAX_RATE_RAD_S
    f_int_des: tuple[float, ...] = field(default=(0.0,) * (N_ARMS * WRENCH_DIM))
    enabled: bool = True
    deadband_n: float = 0.0  # soft deadband on each arm's internal-force error [N]

    def __post_init__(self) -> None:
        for name in ("damping_n_s_per_m", "damping_nm_s_per_rad", "max_speed_m_s", "max_rate_rad_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0.0):
                raise ConfigError(f"{name}={v!r} must be a finite number > 0")
        object.__setattr__(self, "f_int_des", _as_wrench_pair(self.f_int_des, "f_int_des"))
        if not isinstance(self.enabled, (bool, np.bool_)):
            raise ConfigError(f"{self.enabled=} must be a bool")

    @property
    def damping_diag(self) -> np.ndarray:
        """Diagonal of one arm's ``K_d`` (6,): [N·s/m ×3, N·m·s/rad ×3]."""
        return np.array([self.damping_n_s_per_m] * 3 + [self.damping_nm_s_per_rad] * 3)


def _shrink_norm(v: np.ndarray, deadband: float) -> np.ndarray:
    """Soft deadband on rows of v (..., 3): ``v (1 - d/|v|)`` for ``|v| > d``, else 0."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v * np.maximum(0.0, 1.0 - deadband / np.maximum(n, 1e-300))


def _clip_norm(v: np.ndarray, limit: float) -> np.ndarray:
    """Scale rows of v (..., 3) so that ``|v| <= limit``, keeping direction."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v * np.minimum(1.0, limit / np.maximum(n, 1e-300))


class CooperativeAdmittance:
    """Yield twists of the two arms from their wrist wrenches (see the module docstring)."""

    def __init__(self, config: AdmittanceConfig | None = None) -> None:
        self.config = config if config is not None else AdmittanceConfig()
        self._f_des = np.asarray(self.config.f_int_des)  # (12,)
        self._last_f_int = np.zeros((N_ARMS, WRENCH_DIM))

    @property
    def last_internal_wrench(self) -> np.ndarray:
        """``f_int`` (2, 6) of the last update (zeros when it was inactive), a copy."""
        return self._last_f_int.copy()

    def idle(self) -> np.ndarray:
        """:meth:`update` while the object is not held by both grippers: zero yield (2, 6), no internal wrench."""
        self._last_f_int = np.zeros((N_ARMS, WRENCH_DIM))
        return np.zeros((N_ARMS, WRENCH_DIM))

    def update(self, ee_positions_world, object_position_world, wrenches_world, both_grasping: bool) -> np.ndarray:
        """Per-arm yield twists (2, 6) ``[v (m/s); ω (rad/s)]``, world frame.

        ``Δẋ_i = clip(K_d⁻¹ [P (f_c - f_int,des)]_i)`` with ``P = I - G⁺G``,
        ``r_i = ee_i - object``; zero when disabled or unless ``both_grasping``.

        ee_positions_world (2, 3) [m] grasp points; object_position_world (3,) [m];
        wrenches_world (2, 6) the wrench the object exerts on each gripper, world axes,
        torque about the grasp point (shift it with :func:`shift_wrench_reference` if the
        sensor origin differs).
        """
        ee = as_finite_array(ee_positions_world, "ee_positions_world", (3,))
        obj = as_finite_array(object_position_world, "object_position_world", (3,))
        w = as_finite_array(wrenches_world, "wrenches_world", (WRENCH_DIM,))
        if ee.shape != (N_ARMS, 3) or obj.shape != (3,) or w.shape != (N_ARMS, WRENCH_DIM):
            raise GeometryError(
                "update expects ee_positions_world (2, 3), object_position_world (3,), wrenches_world (2, 6); "
                f"got {ee.shape}, {obj.shape}, {w.shape}"
            )
        if not isinstance(both_grasping, (bool, np.bool_)):
            raise GeometryError(f"both_grasping must be a bool, got {type(both_grasping).__name__}")
        zeros = np.zeros((N_ARMS, WRENCH_DIM))
        if not (self.config.enabled and both_grasping):
            self._last_f_int = zeros
            return zeros.copy()
        P = internal_projector(grasp_matrix(ee - obj))
        f_c = w.reshape(-1)  # (12,)
        self._last_f_int = (P @ f_c).reshape(N_ARMS, WRENCH_DIM)
        err = (P @ (f_c - self._f_des)).reshape(N_ARMS, WRENCH_DIM)
        # Deadband: force errors below the sensor's bias level [N] (and torques below a tenth of
        # it [N m]) produce no yield, so a biased reading does not make the grasp drift.
        db = self.config.deadband_n
        if db > 0:
            err[:, :3] = _shrink_norm(err[:, :3], db)
            err[:, 3:] = _shrink_norm(err[:, 3:], 0.1 * db)
        twist = err / self.config.damping_diag
        twist[:, :3] = _clip_norm(twist[:, :3], self.config.max_speed_m_s)
        twist[:, 3:] = _clip_norm(twist[:, 3:], self.config.max_rate_rad_s)
        return twist
