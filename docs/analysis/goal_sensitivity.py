"""Which observation feature turns a BW carrying policy away from the goal (docs/RESULTS.md §3.6).

Runs one legged carrying trial with a checkpoint (capturing the policy's observation windows; K = the
policy's own unless --trial-samples), then,
at the chosen times, predicts the mean of 32 sampled chunks from (a) the trial's own window and
(b) the same window with one feature group replaced by that of the nearest dataset frame (nearest
in both EE positions and the rod position), keeping the trial's own motion over the history. It
prints the mean lateral residual dy = y_target - y_ee [m] of both robots for each swap: the group
whose swap flips dy's sign is the one the policy's direction hinges on.

    python docs/analysis/goal_sensitivity.py --policy docs/results/carrying_v6/policy_rel \
        --dataset-root docs/results/carrying_v6/data/carrying --seed 1018 --times 8.5,9.5
"""

from __future__ import annotations

import argparse
import copy
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from hclm_lerobot.envs.rollout import AsyncChunkPolicy, run_trial
from hclm_lerobot.tasks.session import Session, SessionConfig

GROUPS = {
    "A pos": ("observation.state", slice(0, 3)), "A quat": ("observation.state", slice(3, 7)),
    "B pos": ("observation.state", slice(8, 11)), "B quat": ("observation.state", slice(11, 15)),
    "rod pos": ("observation.environment_state", slice(0, 3)), "rod quat": ("observation.environment_state", slice(3, 7)),
    "goal pos": ("observation.environment_state", slice(7, 10)), "goal quat": ("observation.environment_state", slice(10, 14)),
}


class _Capture:
    """A stand-in for the rerun logger of ``run_trial``: keeps the policy's observation window per step."""

    def __init__(self, policy: AsyncChunkPolicy) -> None:
        self.policy, self.rows = policy, []

    def log_step(self, t, obs, targets, props=None, prefix=""):
        self.rows.append((t, [copy.deepcopy(w) for w in self.policy._window]))

    def set_time(self, t):
        pass

    def log_scalar(self, key, value):
        pass


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", type=Path, required=True)
    p.add_argument("--dataset-root", type=Path, required=True)
    p.add_argument("--seed", type=int, default=1018)
    p.add_argument("--times", default="8.5,9.5", help="comma-separated trial times [s]")
    p.add_argument("--samples", type=int, default=32, help="chunks averaged per probe")
    p.add_argument("--trial-samples", type=int, default=None, help="K of the trial itself (default: the policy's)")
    args = p.parse_args()
    times = [float(t) for t in args.times.split(",")]

    trial_policy = AsyncChunkPolicy(args.policy, num_action_samples=args.trial_samples)
    capture = _Capture(trial_policy)
    session = Session(SessionConfig(task="carrying", orientation="nominal", locomotion="legged"))
    run_trial(session, trial_policy, args.seed, max_steps=int(20 * max(times)) + 2, logger=capture)
    trial_policy.close()
    policy = AsyncChunkPolicy(args.policy, num_action_samples=args.samples)

    df = pd.read_parquet(next((args.dataset_root / "data").rglob("*.parquet")))
    S = np.stack(df["observation.state"].to_numpy()).astype(np.float32)
    E = np.stack(df["observation.environment_state"].to_numpy()).astype(np.float32)
    keys = np.concatenate([S[:, [0, 1, 2, 8, 9, 10]], E[:, 0:3]], axis=1)

    def dy(window) -> tuple[float, float]:
        noise = torch.randn((args.samples, policy.config.horizon, 16), generator=torch.Generator().manual_seed(0))
        chunk, _ = policy._infer(window, noise)
        s = window[-1]["observation.state"]
        return round(float(chunk[:, 1].mean() - s[1]), 4), round(float(chunk[:, 9].mean() - s[9]), 4)

    for target_t in times:
        t, window = min(capture.rows, key=lambda r: abs(r[0] - target_t))
        s, e = window[-1]["observation.state"], window[-1]["observation.environment_state"]
        j = int(np.argmin(np.linalg.norm(keys - np.concatenate([s[[0, 1, 2, 8, 9, 10]], e[0:3]]), axis=1)))
        data = [{"observation.state": S[j - 1], "observation.environment_state": E[j - 1]},
                {"observation.state": S[j], "observation.environment_state": E[j]}]
        print(f"t = {t:.2f} s: trial dy (A, B) = {dy(window)}; nearest dataset frame {j}: dy = {dy(data)}")
        print(f"   trial goal {e[7:10].round(3)}, dataset frame's goal {E[j, 7:10].round(3)}")
        for name, (key, sl) in GROUPS.items():
            swapped = copy.deepcopy(window)
            for w_sw, w in zip(swapped, window, strict=True):
                w_sw[key][sl] = w[key][sl] - window[-1][key][sl] + data[-1][key][sl]
            print(f"   swap {name:9s} -> dy = {dy(swapped)}")
    policy.close()


if __name__ == "__main__":
    main()
