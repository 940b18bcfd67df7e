"""The Table I recipe of each scenario: how its demonstrations are recorded and its policies trained.

``hclm-experiment table1`` reads :data:`TABLE1_RECIPES`, so the command with no tuning options
reproduces docs/RESULTS.md's Table I (§2.1): the paper's policy, which observes both wrist fisheye
images over the observation window and both robots' EE poses and grippers, nothing else
(``use_images=True``, ``use_env_state=False``). ``hclm-experiment table1 --privileged`` reads
:data:`PRIVILEGED_RECIPES` instead: the state-only ablation of §2.2, whose policy reads the props'
and goals' exact poses (``use_images=False``, ``use_env_state=True``) and no image.

Shared by every recipe: 50 kept legged DART demonstrations at σ = 0.015 m (nominal orientation,
the arena's scenery), the wide U-Net ``down_dims (128, 256)`` with a 64-wide step embedding,
batch 64, learning rate 2·10⁻⁴ with a cosine schedule and ``min(500, steps / 10)`` warm-up steps, the ``sample`` target, EMA
weights, training in memory on the CPU, 20 evaluation trials per cell from seed 1000.

Image recipes (§2.1): 8 000 steps, a 2-step window, the policy's default wrist encoder
(:mod:`hclm_lerobot.policies.hclm_diffusion.vision`); BW trained with seeds 0 and 1, both
reported; W trained once and evaluated on 10 trials per cell (enough to show its collapse under
the arbitrary orientation, a failing W trial runs to the time limit). Packing records its
demonstrations with the scenery (floor, furniture) moved by a random yaw and shift per episode
(``scenery="random"``): with the arena's fixed scenery its image BW policy learns the scenery's pose
and collapses under the arbitrary orientation (1/20, 2/20), with random scenery it holds (13/20,
14/20; §2.1). The other scenarios record in the arena's scenery.

Privileged recipes (§2.2, §2.4 says why each choice is what it is):

* carrying: 8 000 steps, a 2-step observation window, training seed 0;
* packing: 8 000 steps, a 2-step window, training seeds 0 and 1 (its cells depend on the
  training seed, so both trainings are evaluated and reported);
* handover_kitchen, handover_warehouse: 14 000 steps, an 8-step window, training seed 0 (for a
  state-only policy the two handovers record identical episodes: only distant decoration differs).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from hclm_lerobot.errors import ConfigError
from hclm_lerobot.tasks.base import Scenery

__all__ = ["PRIVILEGED_RECIPES", "TABLE1_EVAL_SEED_OFFSET", "TABLE1_RECIPES", "TABLE1_TRIALS", "Table1Recipe", "recipe_for"]

TABLE1_TRIALS = 20  # evaluation trials per cell
TABLE1_EVAL_SEED_OFFSET = 1000  # evaluation seeds: seed + 1000 .. (unseen by the recording's seeds 0 ..)
MAX_WARMUP_STEPS = 500


@dataclass(frozen=True)
class Table1Recipe:
    """One scenario's demonstrations and training (see the module docstring for the values)."""

    source: str  # the docs/RESULTS.md section whose figures this recipe produced
    demos: int = 50  # kept (successful) demonstrations
    demo_noise_m: float = 0.015  # DART execution noise on the expert's approaches [m, per-axis std]
    train_steps: int = 8000
    n_obs_steps: int = 2
    image_obs_steps: int | None = None  # the wrist images at the last this many steps (None: every step)
    # The random training crop's side over the resized frame's (HCLMDiffusionConfig.crop_ratio; 1: no
    # crop, the whole frame in training and evaluation). None: the policy's default.
    crop_ratio: float | None = None
    # A random crop window per image in training (the diffusion-policy augmentation); False: the
    # centre window, as in evaluation (HCLMDiffusionConfig.crop_is_random).
    random_crop: bool = True
    down_dims: tuple[int, ...] = (128, 256)
    step_embed_dim: int = 64
    train_seeds: tuple[int, ...] = (0,)  # BW trainings (and W's unless w_train_seeds)
    w_train_seeds: tuple[int, ...] | None = None  # W trainings (None: train_seeds)
    w_trials: int | None = None  # evaluation trials per W cell (None: the study's trials)
    batch_size: int = 64
    lr: float = 2e-4
    prediction_type: str = "sample"
    use_ema: bool = True
    use_images: bool = True
    use_env_state: bool = False
    # Where the demonstrations' floor and furniture are (tasks.base.Scenery; hclm-record --scenery):
    # "fixed" (the arena's) or "random" (a random yaw and shift per episode). Evaluations: always fixed.
    scenery: str = "fixed"

    def __post_init__(self) -> None:
        for name in ("demos", "train_steps", "n_obs_steps", "step_embed_dim", "batch_size"):
            if getattr(self, name) < 1:
                raise ConfigError(f"Table1Recipe.{name}={getattr(self, name)!r} must be >= 1.")
        if not self.down_dims or any(d < 1 for d in self.down_dims):
            raise ConfigError(f"Table1Recipe.down_dims={self.down_dims!r}: give one or more widths >= 1.")
        for name in ("train_seeds", "w_train_seeds"):
            seeds = getattr(self, name)
            if seeds is not None and (not seeds or len(set(seeds)) != len(seeds)):
                raise ConfigError(f"Table1Recipe.{name}={seeds!r}: give one or more distinct seeds.")
        if self.image_obs_steps is not None and not 1 <= self.image_obs_steps <= self.n_obs_steps:
            raise ConfigError(f"Table1Recipe.image_obs_steps={self.image_obs_steps!r} must lie in [1, n_obs_steps={self.n_obs_steps}].")
        if self.crop_ratio is not None and not 0.0 < self.crop_ratio <= 1.0:
            raise ConfigError(f"Table1Recipe.crop_ratio={self.crop_ratio!r} must lie in (0, 1] (1: no crop).")
        if self.w_trials is not None and self.w_trials < 1:
            raise ConfigError(f"Table1Recipe.w_trials={self.w_trials!r} must be >= 1 (or None: the study's trials).")
        if not self.demo_noise_m >= 0:
            raise ConfigError(f"Table1Recipe.demo_noise_m={self.demo_noise_m!r} must be >= 0 m.")
        if not self.lr > 0:
            raise ConfigError(f"Table1Recipe.lr={self.lr!r} must be > 0.")
        if self.prediction_type not in ("epsilon", "sample"):
            raise ConfigError(f"Table1Recipe.prediction_type={self.prediction_type!r} must be 'epsilon' or 'sample'.")
        Scenery.parse(self.scenery)
        if not (self.use_images or self.use_env_state):
            raise ConfigError("Table1Recipe: a policy needs images or the environment state (both are off).")

    def seeds(self, frame: str) -> tuple[int, ...]:
        """The training seeds of ``frame``'s policies (W: ``w_train_seeds`` when set)."""
        return self.w_train_seeds if frame == "W" and self.w_train_seeds is not None else self.train_seeds

    @property
    def warmup_steps(self) -> int:
        """Learning-rate warm-up: ``min(500, train_steps // 10)``."""
        return min(MAX_WARMUP_STEPS, self.train_steps // 10)

    def train_argv(self, seed: int) -> list[str]:
        """The recipe as ``hclm-train`` (``lerobot-train``) options, for the training with ``seed``."""
        flag = {True: "true", False: "false"}
        return [
            f"--steps={self.train_steps}", f"--batch_size={self.batch_size}", f"--seed={seed}",
            f"--save_freq={self.train_steps}",
            f"--policy.use_images={flag[self.use_images]}", f"--policy.use_env_state={flag[self.use_env_state]}",
            f"--policy.n_obs_steps={self.n_obs_steps}",
            *([f"--policy.image_obs_steps={self.image_obs_steps}"] if self.image_obs_steps is not None else []),
            *([f"--policy.crop_ratio={self.crop_ratio}"] if self.crop_ratio is not None else []),
            *([] if self.random_crop else ["--policy.crop_is_random=false"]),
            f"--policy.down_dims=[{','.join(map(str, self.down_dims))}]",
            f"--policy.diffusion_step_embed_dim={self.step_embed_dim}",
            f"--policy.scheduler_warmup_steps={self.warmup_steps}",
            f"--policy.prediction_type={self.prediction_type}", f"--policy.optimizer_lr={self.lr}",
            f"--policy.use_ema={flag[self.use_ema]}",
        ]

    def record_argv(self) -> list[str]:
        """The recipe as ``hclm-record`` options (the demonstrations; ``--episodes`` caps the attempts)."""
        return ["--episodes", str(demo_attempts(self.demos)), "--until-kept", str(self.demos),
                "--demo-noise-m", str(self.demo_noise_m), "--scenery", self.scenery,
                *([] if self.use_images else ["--no-images", "--no-video"])]


def demo_attempts(demos: int) -> int:
    """Seeds a recording may try for ``demos`` successful demonstrations: ``ceil(1.25 demos)``.

    The recording stops at the ``demos``-th success (``hclm-record --until-kept``), so a task whose
    expert drops a few episodes still gets its demonstrations, from the first successful seeds.
    """
    return -(-5 * demos // 4)


_IMAGE = Table1Recipe(source="docs/RESULTS.md §2.1", train_seeds=(0, 1), w_train_seeds=(0,), w_trials=10)
TABLE1_RECIPES: dict[str, Table1Recipe] = {
    "carrying": _IMAGE,
    "packing": replace(_IMAGE, scenery="random"),
    "handover_kitchen": _IMAGE,
    "handover_warehouse": _IMAGE,
}

_PRIVILEGED = Table1Recipe(source="docs/RESULTS.md §2.2", use_images=False, use_env_state=True)
_PRIVILEGED_HANDOVER = replace(_PRIVILEGED, train_steps=14000, n_obs_steps=8)
PRIVILEGED_RECIPES: dict[str, Table1Recipe] = {
    "carrying": _PRIVILEGED,
    "packing": replace(_PRIVILEGED, train_seeds=(0, 1)),
    "handover_kitchen": _PRIVILEGED_HANDOVER,
    "handover_warehouse": _PRIVILEGED_HANDOVER,
}


def recipe_for(task: str, privileged: bool = False) -> Table1Recipe:
    """The Table I recipe of ``task`` (``privileged``: the state-only ablation's; ConfigError
    naming the scenarios that have one)."""
    recipes = PRIVILEGED_RECIPES if privileged else TABLE1_RECIPES
    try:
        return recipes[task]
    except KeyError:
        raise ConfigError(f"no Table I recipe for task {task!r}; recipes: {sorted(recipes)}") from None
