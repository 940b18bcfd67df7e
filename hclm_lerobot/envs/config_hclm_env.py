"""LeRobot env config ``hclm`` (``lerobot-eval --env.type=hclm``)."""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig

from hclm_lerobot.datasets.policy_frame import CAMERA_NAMES
from hclm_lerobot.datasets.schema import ACTION, IMAGE_KEYS, OBS_ENV_STATE, OBS_STATE, STATE_DIM
from hclm_lerobot.errors import ConfigError
from hclm_lerobot.geometry.canonical import Frame



@EnvConfig.register_subclass("hclm")
@dataclass
class HCLMEnvConfig(EnvConfig):
    """One HCLM task for ``lerobot-eval`` (the env: :class:`hclm_lerobot.envs.hclm_env.HCLMEnv`).

    ``frame`` must be the evaluated policy's frame (its ``config.json`` "frame"): the env reports
    observations and reads actions in it. ``use_images=false`` skips rendering the wrist cameras
    (for state-only policies). ``episode_length`` [steps] defaults to the task's time limit.
    ``qp_fallback`` is the whole-body controller's ``WBCConfig.qp_fallback`` (None: its default).
    ``scenery`` places the floor and furniture per episode (``tasks.base.Scenery``: fixed, layout
    or random; ``SessionConfig.scenery``); ``target_mark=true`` marks the task's target with
    a visual-only disc (an ablation; ``SessionConfig.target_mark``).
    """

    task: str | None = "handover_kitchen"
    fps: int = 20
    orientation: str = "nominal"
    frame: str = "BW"
    locomotion: str = "legged"
    scenery: str = "fixed"
    target_mark: bool = False
    camera_height: int = 128
    camera_width: int = 128
    use_images: bool = True
    episode_length: int | None = None
    admittance: bool = True
    qp_fallback: str | None = None  # "hold" | "relax"; None: the controller's default

    def __post_init__(self) -> None:
        from hclm_lerobot.tasks.registry import make_scenario
        from hclm_lerobot.tasks.session import SessionConfig, policy_rate_hz, wbc_config

        if self.task is None:
            raise ConfigError("--env.task is required (e.g. handover_kitchen).")
        self.frame = Frame.parse(self.frame).name
        rate = policy_rate_hz()
        if self.fps != rate:
            raise ConfigError(f"{self.fps=} must equal the policy rate {rate} Hz.")
        if self.episode_length is not None and self.episode_length < 1:
            raise ConfigError(f"{self.episode_length=} must be >= 1 (or None for the task's time limit).")
        SessionConfig(
            task=self.task,
            orientation=self.orientation,
            locomotion=self.locomotion,
            scenery=self.scenery,
            camera_height=self.camera_height,
            camera_width=self.camera_width,
        )  # validates the names and the camera size
        wbc_config(self.qp_fallback)  # validates the fallback's name
        env_dim = make_scenario(self.task).env_state_dim
        if not self.features:
            self.features = {
                ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(STATE_DIM,)),
                "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(STATE_DIM,)),
                "environment_state": PolicyFeature(type=FeatureType.ENV, shape=(env_dim,)),
            }
            if self.use_images:
                for cam in CAMERA_NAMES:
                    self.features[f"pixels/{cam}"] = PolicyFeature(
                        type=FeatureType.VISUAL, shape=(self.camera_height, self.camera_width, 3)
                    )
        if not self.features_map:
            self.features_map = {
                ACTION: ACTION,
                "agent_pos": OBS_STATE,
                "environment_state": OBS_ENV_STATE,
                **{f"pixels/{cam}": key for cam, key in zip(CAMERA_NAMES, IMAGE_KEYS, strict=True)},
            }

    @property
    def gym_kwargs(self) -> dict:
        return {
            "task": self.task,
            "orientation": self.orientation,
            "frame": self.frame,
            "locomotion": self.locomotion,
            "scenery": self.scenery,
            "target_mark": self.target_mark,
            "camera_height": self.camera_height,
            "camera_width": self.camera_width,
            "use_images": self.use_images,
            "episode_length": self.episode_length,
            "admittance": self.admittance,
            "qp_fallback": self.qp_fallback,
        }

    def create_envs(self, n_envs: int, use_async_envs: bool = False) -> dict[str, dict[int, gym.vector.VectorEnv]]:
        """``{"hclm": {0: VectorEnv}}`` of ``n_envs`` :class:`HCLMEnv` (no gym registry involved).

        Each env is wrapped in LeRobot's ``FreezeAfterEpisodeEnd`` so that a finished sub-env is not
        rebuilt by the vector env's autoreset while the others run on.
        """
        from gymnasium.vector import AutoresetMode
        from lerobot.envs.utils import FreezeAfterEpisodeEnd

        kwargs = self.gym_kwargs

        def make_one() -> gym.Env:
            from hclm_lerobot.envs.hclm_env import HCLMEnv

            return FreezeAfterEpisodeEnd(HCLMEnv(**kwargs))

        if use_async_envs and n_envs > 1:
            vec = gym.vector.AsyncVectorEnv(
                [make_one] * n_envs, autoreset_mode=AutoresetMode.SAME_STEP, context="forkserver"
            )
        else:
            vec = gym.vector.SyncVectorEnv([make_one] * n_envs, autoreset_mode=AutoresetMode.SAME_STEP)
        return {self.type: {0: vec}}
