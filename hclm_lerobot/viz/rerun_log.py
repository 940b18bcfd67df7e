"""Rerun recordings (.rrd) of episodes: base and EE frames, targets, wrist images, internal force.

One :class:`RerunLogger` writes one file through its own ``rr.RecordingStream`` (nothing global is
touched, nothing is spawned or served). Time is the simulated time on the timeline ``sim_time``
(``set_time(..., duration=t)``, rerun-sdk 0.33). Entity paths, under an optional ``prefix`` (e.g.
one per trial)::

    {prefix}/world/robot{i}/base      Transform3D + axes   base pose (world) [m]
    {prefix}/world/robot{i}/ee        Transform3D + axes   end-effector pose (world)
    {prefix}/world/robot{i}/target    Points3D             commanded EE position (world)
    {prefix}/world/props/{name}       Transform3D + axes   task props (world)
    {prefix}/robot{i}/wrist           Image                wrist fisheye view
    {prefix}/wbc/internal_force_n     Scalars              ‖f_int‖ [N] while both hold one object
    {prefix}/robot{i}/gripper         Scalars              gripper command (0 open, 1 closed)

Each frame's axes (``TransformAxes3D``) are logged once, static; its ``Transform3D`` at every step.

Open the file with ``rerun FILE.rrd``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr

__all__ = ["RerunLogger"]

AXIS_LENGTH_M = 0.1  # drawn length of each frame's axes [m]
TARGET_RADIUS_M = 0.015
TIMELINE = "sim_time"


def _xyzw(q_wxyz: np.ndarray) -> rr.Quaternion:
    w, x, y, z = (float(v) for v in q_wxyz)
    return rr.Quaternion(xyzw=[x, y, z, w])


class RerunLogger:
    """Writes an .rrd file at ``path`` (parent folders created); use as a context manager or call :meth:`close`."""

    def __init__(self, path: str | Path, application_id: str = "hclm_lerobot") -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._rec = rr.RecordingStream(application_id)
        self._rec.save(self.path)
        self._closed = False
        self._axes_logged: set[str] = set()

    def __enter__(self) -> "RerunLogger":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def set_time(self, time_s: float) -> None:
        """Simulated time [s] of what is logged next."""
        self._rec.set_time(TIMELINE, duration=float(time_s))

    def log_pose(self, entity: str, pos: np.ndarray, quat_wxyz: np.ndarray) -> None:
        """A frame (pos [m], unit quaternion w, x, y, z) drawn with its axes (logged once per entity, static)."""
        self._rec.log(entity, rr.Transform3D(translation=np.asarray(pos, dtype=float), quaternion=_xyzw(quat_wxyz)))
        if entity not in self._axes_logged:
            self._rec.log(entity, rr.TransformAxes3D(AXIS_LENGTH_M), static=True)
            self._axes_logged.add(entity)

    def log_points(self, entity: str, points: np.ndarray, colors=None) -> None:
        self._rec.log(entity, rr.Points3D(np.atleast_2d(points), radii=TARGET_RADIUS_M, colors=colors))

    def log_image(self, entity: str, image: np.ndarray) -> None:
        self._rec.log(entity, rr.Image(np.asarray(image)))

    def log_scalar(self, entity: str, value: float) -> None:
        self._rec.log(entity, rr.Scalars(float(value)))

    def log_step(
        self,
        time_s: float,
        observation,
        targets=None,
        internal_force_n: float | None = None,
        props: dict[str, tuple[np.ndarray, np.ndarray]] | None = None,
        prefix: str = "",
    ) -> None:
        """Everything about one instant of a session.

        Args:
            time_s: simulated time [s].
            observation: a :class:`~hclm_lerobot.tasks.session.Observation` (world frame; images
                logged when present).
            targets: the commanded EE targets (anything with ``pos (2, 3)`` and ``gripper (2,)``).
            internal_force_n: ‖f_int‖ [N] of the cooperative admittance, if known.
            props: name -> (pos, quat) of task props to draw.
            prefix: entity path prefix, e.g. ``"trial_0"``.
        """
        root = f"{prefix.strip('/')}/" if prefix else ""
        self.set_time(time_s)
        for i in range(len(observation.ee_pos)):
            robot = f"{root}world/robot{i + 1}"
            self.log_pose(f"{robot}/base", observation.base_pos[i], observation.base_quat[i])
            self.log_pose(f"{robot}/ee", observation.ee_pos[i], observation.ee_quat[i])
            if targets is not None:
                self.log_points(f"{robot}/target", targets.pos[i], colors=[255, 80, 0])
                self.log_scalar(f"{root}robot{i + 1}/gripper", targets.gripper[i])
            if observation.images is not None:
                self.log_image(f"{root}robot{i + 1}/wrist", observation.images[i])
        for name, (pos, quat) in (props or {}).items():
            self.log_pose(f"{root}world/props/{name}", pos, quat)
        if internal_force_n is not None:
            self.log_scalar(f"{root}wbc/internal_force_n", internal_force_n)

    def close(self) -> None:
        """Flush everything to the file and close it (idempotent)."""
        if not self._closed:
            self._rec.flush()
            self._rec.disconnect()
            self._closed = True
