"""The target safety filter: what any policy or teleoperator asks for, bounded before the WBC sees it.

:meth:`Session.step <hclm_lerobot.tasks.session.Session.step>` passes every waypoint through
:meth:`TargetFilter.apply` (world frame, both robots), so it stands between every action source
(scripted expert, diffusion policy, teleoperator, env) and the whole-body controller. Per robot
``i`` with target position ``p``, quaternion ``q`` (w, x, y, z) and gripper command ``g``:

Rejected (``ActionError``, nothing applied) — nothing sensible can be done:

* anything that is not a real number: strings, booleans, ``None``, objects (``"0.3"`` and ``True``
  are not numbers here, although ``float()`` would take them);
* shapes other than ``p (2, 3)``, ``q (2, 4)``, ``g (2,)``; NaN or inf anywhere;
* ``|p_k| > max_abs_position_m`` (a world coordinate beyond any arena: a broken output, not a
  target), ``|g| > max_abs_gripper``;
* ``‖q‖ ∉ [quat_norm_min, quat_norm_max]`` (a zero, tiny or overflowing quaternion such as one
  scaled by 1e300, whose direction cannot be trusted).

Clipped (counted in :attr:`TargetFilter.counts`) — the nearest safe target is unambiguous:

* **quaternion** ``q ← q / ‖q‖`` when ``|‖q‖ − 1| > quat_tolerance`` (``quat_normalised``);
* **gripper** ``g ← clip(g, 0, 1)`` (``gripper_clipped``);
* **height** ``p_z ← max(p_z, z_floor + min_ee_height_m)`` (``height_clipped``): the EE stays
  ``min_ee_height_m`` above the floor;
* **reach** with the shoulder ``s_i`` (the arm's shoulder-pitch axis, where joint 2 sits, in the
  world now) and ``R = arm_reach_m + base_lead_m``: if ``‖p − s_i‖ > R`` then
  ``p ← s_i + R (p − s_i) / ‖p − s_i‖`` (``reach_clipped``). ``arm_reach_m`` is the chain's length
  from the shoulder to the EE, ``Σ_k ‖o_k‖`` over the joint-origin offsets ``o_3 … o_6`` and the EE
  offset (:func:`arm_reach_m`) — by the triangle inequality no joint configuration puts the EE
  farther; ``base_lead_m`` is how far a waypoint may lead the shoulder while the base walks after it
  (the whole-body controller moves the base towards the EE target).

The height clip runs after the reach clip, so a target ends up inside the reach ball or, when
the ball dips below the floor margin, on the margin plane. Counts are per episode (:meth:`reset`).
"""

from __future__ import annotations

import numbers
from collections import Counter
from dataclasses import dataclass

import numpy as np

from hclm_lerobot.errors import ActionError, ConfigError
from hclm_lerobot.sim import arx5_params as arx

__all__ = ["CLIP_KINDS", "TargetFilter", "TargetFilterConfig", "arm_reach_m", "as_number_array"]

N_ROBOTS = 2
CLIP_KINDS = ("reach_clipped", "height_clipped", "quat_normalised", "gripper_clipped")
SHOULDER_BODY = arx.ARM_JOINTS[1].child  # link2: its origin lies on the shoulder-pitch axis (joint 2)


def arm_reach_m() -> float:
    """``Σ ‖o_k‖``: joint origins 3..6 (each in its parent's frame) and the EE offset in link 6 [m]."""
    offsets = [j.origin_xyz_m for j in arx.ARM_JOINTS[2:]] + [arx.EE_OFFSET_M]
    return float(sum(np.linalg.norm(o) for o in offsets))


@dataclass(frozen=True)
class TargetFilterConfig:
    """Bounds of :class:`TargetFilter` (module docstring)."""

    min_ee_height_m: float = 0.05  # EE above the floor
    base_lead_m: float = 0.6  # how far a target may lead the shoulder beyond the arm's reach
    max_abs_position_m: float = 100.0
    max_abs_gripper: float = 10.0
    quat_norm_min: float = 0.1
    quat_norm_max: float = 10.0
    quat_tolerance: float = 1e-3  # |‖q‖ − 1| above this counts as a normalisation
    floor_z_m: float = 0.0

    def __post_init__(self) -> None:
        values = {k: getattr(self, k) for k in self.__dataclass_fields__}
        if not all(isinstance(v, numbers.Real) and not isinstance(v, bool) and np.isfinite(v) for v in values.values()):
            raise ConfigError(f"TargetFilterConfig values must be finite numbers: {values}")
        if self.min_ee_height_m < 0 or self.base_lead_m < 0 or self.quat_tolerance < 0:
            raise ConfigError(f"{self.min_ee_height_m=}, {self.base_lead_m=}, {self.quat_tolerance=} must be >= 0")
        if self.max_abs_position_m <= 0 or self.max_abs_gripper < 1:
            raise ConfigError(f"{self.max_abs_position_m=} must be > 0 and {self.max_abs_gripper=} >= 1")
        if not 0 < self.quat_norm_min < 1 < self.quat_norm_max:
            raise ConfigError(f"need 0 < {self.quat_norm_min=} < 1 < {self.quat_norm_max=}")

    @property
    def reach_m(self) -> float:
        """``R = arm_reach_m() + base_lead_m``."""
        return arm_reach_m() + self.base_lead_m


def as_number_array(value, name: str, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as a float array of ``shape``; strings, booleans and other non-numbers raise ActionError."""
    if isinstance(value, np.ndarray):
        arr = value
        if arr.dtype.kind not in "iuf":
            raise ActionError(f"{name} must hold real numbers, got dtype {arr.dtype}; nothing was applied")
    else:
        items = np.asarray(value, dtype=object)
        for item in items.reshape(-1):
            if isinstance(item, (bool, np.bool_)) or not isinstance(item, (numbers.Real, np.integer, np.floating)):
                raise ActionError(f"{name} must hold real numbers, got {item!r} ({type(item).__name__}); nothing was applied")
        arr = items
    try:
        arr = np.asarray(arr, dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ActionError(f"{name} must hold real numbers: {exc}; nothing was applied") from None
    if arr.shape != shape:
        raise ActionError(f"{name} must have shape {shape}, got {arr.shape}; nothing was applied")
    if not np.all(np.isfinite(arr)):
        raise ActionError(f"{name} contains NaN or inf ({arr.tolist()}); nothing was applied")
    return arr


class TargetFilter:
    """Bounds both robots' world-frame EE targets (module docstring); counts its clips per episode."""

    def __init__(self, config: TargetFilterConfig | None = None) -> None:
        self.config = config or TargetFilterConfig()
        self.counts: Counter = Counter({k: 0 for k in CLIP_KINDS})

    def reset(self) -> None:
        self.counts = Counter({k: 0 for k in CLIP_KINDS})

    def check(self, pos, quat, gripper) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The rejections only (ActionError); returns float arrays, unclipped."""
        cfg = self.config
        pos = as_number_array(pos, "EE target position", (N_ROBOTS, 3))
        quat = as_number_array(quat, "EE target quaternion", (N_ROBOTS, 4))
        gripper = as_number_array(gripper, "gripper command", (N_ROBOTS,))
        if np.any(np.abs(pos) > cfg.max_abs_position_m):
            raise ActionError(f"EE target position {pos.tolist()} is beyond ±{cfg.max_abs_position_m} m of the world "
                              "origin; nothing was applied")
        if np.any(np.abs(gripper) > cfg.max_abs_gripper):
            raise ActionError(f"gripper command {gripper.tolist()} is beyond ±{cfg.max_abs_gripper} (0 open, 1 closed); "
                              "nothing was applied")
        with np.errstate(over="ignore"):
            norms = np.sqrt(np.sum(quat * quat, axis=1))
        if not np.all((norms >= cfg.quat_norm_min) & (norms <= cfg.quat_norm_max)):
            raise ActionError(f"EE target quaternion norms {norms.tolist()} are outside [{cfg.quat_norm_min}, "
                              f"{cfg.quat_norm_max}]; cannot normalise; nothing was applied")
        return pos, quat, gripper

    def apply(self, pos, quat, gripper, shoulders_world) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Filtered ``(pos (2, 3), unit quat (2, 4), gripper (2,))``; ``shoulders_world`` (2, 3) the ``s_i``."""
        cfg = self.config
        pos, quat, gripper = self.check(pos, quat, gripper)
        norms = np.linalg.norm(quat, axis=1)
        self.counts["quat_normalised"] += int(np.sum(np.abs(norms - 1.0) > cfg.quat_tolerance))
        quat = quat / norms[:, None]
        clipped_g = np.clip(gripper, 0.0, 1.0)
        self.counts["gripper_clipped"] += int(np.sum(clipped_g != gripper))
        out = pos.copy()
        reach = cfg.reach_m
        for i, shoulder in enumerate(np.asarray(shoulders_world, dtype=float)):
            d = out[i] - shoulder
            dist = float(np.linalg.norm(d))
            if dist > reach:
                out[i] = shoulder + d * (reach / dist)
                self.counts["reach_clipped"] += 1
            z_min = cfg.floor_z_m + cfg.min_ee_height_m
            if out[i, 2] < z_min:
                out[i, 2] = z_min
                self.counts["height_clipped"] += 1
        return out, quat, clipped_g

    def summary(self) -> dict[str, int]:
        return {k: int(self.counts[k]) for k in CLIP_KINDS}
