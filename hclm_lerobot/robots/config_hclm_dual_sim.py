"""Configuration of the simulated dual Go2+ARX5 robot (LeRobot robot type ``hclm_dual_sim``)."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.robots.config import RobotConfig

from hclm_lerobot.errors import ConfigError
from hclm_lerobot.geometry.canonical import Frame


@RobotConfig.register_subclass("hclm_dual_sim")
@dataclass
class HCLMDualSimConfig(RobotConfig):
    """Both quadruped manipulators of one task scene, driven through the whole-body controller.

    Observations and actions are the 16 floats of ``datasets.schema.STATE_NAMES`` (per robot: EE
    position [m], EE quaternion (w, x, y, z), gripper 0 open .. 1 closed) in ``frame`` ("BW":
    canonical, relative to robot 1's base at the episode start; "W": world), plus the two wrist
    fisheye images (``camera_height`` x ``camera_width`` RGB) unless ``render_cameras`` is false.

    Episodes: the ``k``-th episode since connecting uses seed ``seed + k`` (see
    ``HCLMDualSim.reset_episode``); under ``lerobot-record`` the ``k`` is the dataset's episode index
    (``reset_on_record_announcement``).
    """

    task: str = "handover_kitchen"
    orientation: str = "nominal"  # "nominal" | "arbitrary" (a random global yaw + shift per episode)
    frame: str = "BW"
    fps: int = 20  # must equal the whole-body controller's waypoint rate (20 Hz)
    camera_height: int = 128  # [px]
    camera_width: int = 128  # [px]
    locomotion: str = "legged"  # "legged" (trained Go2 policy) | "ideal" (bases follow the twist exactly)
    seed: int = 0
    render_cameras: bool = True
    admittance: bool = True
    qp_fallback: str | None = None  # WBCConfig.qp_fallback: "hold" | "relax"; None: the controller's default
    # Execution noise on expert-driven episodes [m] (DART; tasks.session): recorded actions stay clean.
    demo_noise_m: float = 0.0
    # Where each episode puts the floor and furniture: "fixed" | "layout" | "random" (tasks.base.Scenery).
    scenery: str = "fixed"
    # The target mark on the task's marked target (SessionConfig.target_mark); False: unmarked.
    target_mark: bool = False
    # Start episode k (seed + k) when lerobot-record announces "Recording episode k" (its only
    # per-episode signal; see HCLMDualSim's docstring).
    reset_on_record_announcement: bool = True

    def __post_init__(self) -> None:
        super().__post_init__()
        from hclm_lerobot.tasks.session import policy_rate_hz  # the simulation stack: imported when configured

        self.frame = Frame.parse(self.frame).name  # "BW" | "W"; ConfigError otherwise
        rate_hz = policy_rate_hz()
        if self.fps != rate_hz:
            raise ConfigError(
                f"{self.fps=} must equal the whole-body controller's waypoint rate ({rate_hz} Hz): one "
                f"action is one {1000 // rate_hz} ms waypoint. Record with --dataset.fps={rate_hz}."
            )
        self.session_config()  # validates task, orientation, locomotion and camera size

    def session_config(self):
        """The :class:`~hclm_lerobot.tasks.session.SessionConfig` this robot runs (validated)."""
        from hclm_lerobot.tasks.session import SessionConfig, wbc_config

        return SessionConfig(
            task=self.task,
            orientation=self.orientation,
            seed=self.seed,
            locomotion=self.locomotion,
            camera_height=self.camera_height,
            camera_width=self.camera_width,
            render_cameras=self.render_cameras,
            admittance=self.admittance,
            demo_noise_m=self.demo_noise_m,
            scenery=self.scenery,
            target_mark=self.target_mark,
            wbc=wbc_config(self.qp_fallback),
        )

