"""Task framework: scenarios, seeded layouts (nominal / arbitrary), outcomes, scripted experts.

A scenario places robots, tables and props from a seeded RNG (``initialize_episode``), says
what the policy may observe about objects (``environment_state``), judges the episode
(``evaluate``) and provides a scripted expert that emits 20 Hz waypoints in the policy's action
space: both arms' absolute EE poses (world frame here; the session maps them to the frame in
use) and binary gripper commands.

Orientation ``nominal`` randomises placements within stated ranges around a nominal layout;
``arbitrary`` further applies one global rigid transform ``g`` — a yaw uniform in [−π, π) and a
planar translation uniform in ``±ARBITRARY_TRANSLATION_M`` — to the whole layout (robots,
tables, props, targets).

The scenery (the arena's floor and decorative furniture) is placed per episode by a
:class:`Scenery` mode: ``fixed`` (where the arena builds it: an arbitrary layout turns and shifts
inside it, the task as defined), ``layout`` (moved with the layout's ``g``: an arbitrary layout
then looks like a nominal one to the wrist cameras, an ablation) or ``random`` (moved by ``h⁻¹``,
``h`` drawn like an arbitrary ``g`` from the episode seed's own stream: the layout then sits in the
scenery as an arbitrary one does, while the layouts themselves are those of ``fixed``;
demonstrations in varied surroundings).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from typing import NamedTuple

import numpy as np

from hclm_lerobot.choices import Choice
from hclm_lerobot.errors import ConfigError
from hclm_lerobot.geometry import quat_from_yaw, quat_mul, slerp

ARBITRARY_TRANSLATION_M = 1.5


class Orientation(Choice):
    NOMINAL = "nominal"
    ARBITRARY = "arbitrary"


class FailureReason(str, Enum):
    TIMEOUT = "timeout"
    DROP = "drop"
    COLLISION = "collision"
    FALL = "fall"
    SIM_ERROR = "sim_error"


class Outcome(NamedTuple):
    done: bool
    success: bool
    reason: str | None  # a FailureReason value when done and not successful


@dataclass(frozen=True)
class PlanarTransform:
    """The global layout transform ``g``: ``p' = Rz(yaw) p + t`` (planar), ``ψ' = ψ + yaw``."""

    yaw_rad: float = 0.0
    translation_m: tuple[float, float] = (0.0, 0.0)

    def point(self, p: np.ndarray) -> np.ndarray:
        p = np.asarray(p, dtype=float)
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        out = p.copy()
        out[..., 0] = c * p[..., 0] - s * p[..., 1] + self.translation_m[0]
        out[..., 1] = s * p[..., 0] + c * p[..., 1] + self.translation_m[1]
        return out

    def direction(self, v: np.ndarray) -> np.ndarray:
        v = np.asarray(v, dtype=float)
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        out = v.copy()
        out[..., 0] = c * v[..., 0] - s * v[..., 1]
        out[..., 1] = s * v[..., 0] + c * v[..., 1]
        return out

    def yaw(self, psi: float) -> float:
        return float(psi + self.yaw_rad)

    def quat(self, q: np.ndarray) -> np.ndarray:
        return quat_mul(quat_from_yaw(self.yaw_rad), q)

    def inverse(self) -> "PlanarTransform":
        """``g⁻¹``: ``p = Rz(−yaw) (p' − t)``, i.e. yaw ``−yaw`` and translation ``−Rz(−yaw) t``."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        tx, ty = self.translation_m
        return PlanarTransform(-self.yaw_rad, (-(c * tx + s * ty), -(-s * tx + c * ty)))


class Scenery(Choice):
    """Where each episode puts the scenery (module docstring)."""

    FIXED = "fixed"
    LAYOUT = "layout"
    RANDOM = "random"


def scenery_transform(mode: Scenery, layout_transform: "PlanarTransform", rng: np.random.Generator) -> "PlanarTransform":
    """The scenery's transform for one episode: identity (fixed), the layout's ``g`` (layout), or
    ``h⁻¹`` with ``h`` drawn from ``rng`` as :func:`sample_transform` draws an arbitrary ``g`` (random)."""
    if mode is Scenery.FIXED:
        return PlanarTransform()
    if mode is Scenery.LAYOUT:
        return layout_transform
    return sample_transform(rng, Orientation.ARBITRARY).inverse()


def sample_transform(rng: np.random.Generator, orientation: Orientation) -> PlanarTransform:
    if orientation is Orientation.NOMINAL:
        return PlanarTransform()
    return PlanarTransform(
        float(rng.uniform(-math.pi, math.pi)),
        tuple(rng.uniform(-ARBITRARY_TRANSLATION_M, ARBITRARY_TRANSLATION_M, size=2).tolist()),
    )


def min_jerk(s: float) -> float:
    """Minimum-jerk time scaling ``10 s³ − 15 s⁴ + 6 s⁵`` on [0, 1]."""
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10 - 15 * s + 6 * s * s)


class Pose(NamedTuple):
    pos: np.ndarray  # (3,)
    quat: np.ndarray  # (4,)


def interpolate_pose(a: Pose, b: Pose, s: float) -> Pose:
    return Pose((1 - s) * a.pos + s * b.pos, slerp(a.quat, b.quat, s))


@dataclass
class Segment:
    """One phase of a scripted expert for both arms.

    ``targets(ctx)`` returns the two end poses; with ``track`` it is re-evaluated every step
    (follow a moving object), otherwise once at the segment's start. The waypoint moves from the
    previous segment's end poses to the targets with a minimum-jerk profile over ``duration_s``,
    then holds. ``shared`` names the prop both grippers hold during the segment (admittance on).
    ``done(ctx)`` may end the segment early once the profile has finished (``min`` wait).
    """

    name: str
    duration_s: float
    targets: Callable[["ExpertContext"], tuple[Pose, Pose]]
    gripper: tuple[float, float]
    track: bool = False
    shared: str | None = None
    hold_s: float = 0.0
    # After the profile (and hold), keep holding until every EE is within this distance [m] of
    # its target, for at most ``settle_max_s`` (a closed-loop wait; None: no wait).
    settle_tol_m: float | None = None
    settle_max_s: float = 2.0


@dataclass
class ExpertContext:
    """What a scripted expert may look at: privileged world-frame state of the session."""

    time_s: float
    ee: tuple[Pose, Pose]
    base: tuple[Pose, Pose]
    props: dict[str, Pose]
    layout: "Layout"
    prev: tuple[Pose, Pose] | None = None  # the previous segment's end targets (hold these, not ee)


@dataclass
class Layout:
    """One episode's placements (world frame, after the global transform)."""

    transform: PlanarTransform
    base_xy_yaw: tuple[tuple[float, float, float], tuple[float, float, float]]
    tables: dict[str, tuple[float, float, float]]  # name -> (x, y, yaw)
    props: dict[str, Pose]
    targets: dict[str, np.ndarray] = field(default_factory=dict)  # named world points


class ScriptedExpert:
    """Plays a list of :class:`Segment` s at the policy rate (see :class:`Segment`)."""

    def __init__(self, segments: list[Segment], waypoint_dt_s: float = 0.05, time_scale: float = 1.0) -> None:
        if not segments:
            raise ConfigError("a scripted expert needs at least one segment")
        if not 0.25 <= time_scale <= 4.0:
            raise ConfigError(f"{time_scale=} must be in [0.25, 4]")
        self.time_scale = time_scale
        self.segments = segments
        self.dt = waypoint_dt_s
        self.reset()

    def reset(self) -> None:
        self._index = 0
        self._t_in = 0.0
        self.exploration_weight = np.zeros(2)  # of the last waypoint from act(); see below
        self._start: tuple[Pose, Pose] | None = None
        self._end: tuple[Pose, Pose] | None = None

    @property
    def finished(self) -> bool:
        return self._index >= len(self.segments)

    def _exploration_weight(self, duration: float) -> np.ndarray:
        """Per robot, the weight in [0, 1] of execution noise on the current waypoint (DART).

        Noise belongs to *approaches*: robot i's gripper is open now and closes in a later segment.
        Then the weight is 1, except in the segment right before the close, where it fades as
        ``1 - s`` with ``s`` the segment's profile progress (so the noise is gone when the grasp
        settles and closes). It is 0 while the gripper is closed, after the robot's last grasp
        (a retreat next to a held or placed object is not worth perturbing), and once the script
        has finished. A demonstration perturbed this way visits states off the nominal approach
        and labels them with the expert's target, i.e. with the correction.
        """
        w = np.zeros(2)
        if self.finished:
            return w
        seg = self.segment
        progress = min(1.0, self._t_in / duration) if duration > 0 else 1.0
        for i in range(2):
            if seg.gripper[i] >= 0.5:
                continue
            later = [j for j in range(self._index + 1, len(self.segments)) if self.segments[j].gripper[i] >= 0.5]
            if later:
                w[i] = 1.0 - progress if later[0] == self._index + 1 else 1.0
        return w

    @property
    def segment(self) -> Segment:
        return self.segments[min(self._index, len(self.segments) - 1)]

    def act(self, ctx: ExpertContext) -> tuple[np.ndarray, np.ndarray, np.ndarray, str | None]:
        """Next waypoint: (pos (2, 3), quat (2, 4), gripper (2,), shared prop or None)."""
        if self._start is None:
            self._start = ctx.ee
        ctx.prev = self._start
        seg = self.segment
        if self._end is None or (seg.track and not self.finished):
            self._end = seg.targets(ctx)
        duration = seg.duration_s * self.time_scale
        s = min_jerk(self._t_in / duration) if duration > 0 else 1.0
        poses = [interpolate_pose(self._start[i], self._end[i], s) for i in range(2)]
        out = (
            np.stack([p.pos for p in poses]),
            np.stack([p.quat for p in poses]),
            np.array(seg.gripper, dtype=float),
            seg.shared,
        )
        self.exploration_weight = self._exploration_weight(duration)
        if not self.finished:
            self._t_in += self.dt
            profile_done = self._t_in >= duration + seg.hold_s * self.time_scale - 1e-9
            if profile_done and seg.settle_tol_m is not None:
                err = max(float(np.linalg.norm(ctx.ee[i].pos - self._end[i].pos)) for i in range(2))
                waited = self._t_in - duration - seg.hold_s * self.time_scale
                profile_done = err <= seg.settle_tol_m or waited >= seg.settle_max_s
            if profile_done:
                self._start = self._end
                self._end = None
                self._t_in = 0.0
                self._index += 1
        return out
