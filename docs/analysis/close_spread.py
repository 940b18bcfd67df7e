"""Sampling spread and bias of a policy's target at the gripper close, on its own dataset (RESULTS §3.6).

For the first close of each robot in the first N episodes, the policy gets the dataset's observation
window 4 steps before the close and samples M single chunks (K = 1, M noises); at the close step it
prints, per robot, the dataset target's height above the nearest prop's centre, the mean sampled
one, the per-axis error of the mean against the dataset target, and the per-axis standard deviation
over the M samples (the noise a single sampled chunk carries).

    python docs/analysis/close_spread.py --policy docs/results/carrying_v6/policy_rel \
        --dataset-root docs/results/carrying_v6/data/carrying --episodes 25 --draws 16
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from hclm_lerobot.envs.rollout import AsyncChunkPolicy

LEAD = 4  # steps between the observation and the close


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", type=Path, required=True)
    p.add_argument("--dataset-root", type=Path, required=True)
    p.add_argument("--episodes", type=int, default=25)
    p.add_argument("--draws", type=int, default=16)
    args = p.parse_args()
    policy = AsyncChunkPolicy(args.policy, num_action_samples=1)
    df = pd.read_parquet(next((args.dataset_root / "data").rglob("*.parquet")))
    S = np.stack(df["observation.state"].to_numpy()).astype(np.float32)
    A = np.stack(df["action"].to_numpy())
    E = np.stack(df["observation.environment_state"].to_numpy()).astype(np.float32)
    ep = df["episode_index"].to_numpy()
    rows = {0: [], 1: []}
    for e in np.unique(ep)[: args.episodes]:
        idx = np.flatnonzero(ep == e)
        for r in range(2):
            g = A[idx, 8 * r + 7]
            k = np.flatnonzero((g[1:] > 0.5) & (g[:-1] <= 0.5))
            if not len(k):
                continue
            tc = idx[k[0] + 1]
            t = tc - LEAD
            window = [{"observation.state": S[i], "observation.environment_state": E[i]} for i in (t - 1, t)]
            draws = []
            for n in range(args.draws):
                noise = torch.randn((1, policy.config.horizon, 16), generator=torch.Generator().manual_seed(n))
                chunk, _ = policy._infer(window, noise)
                draws.append(chunk[LEAD, 8 * r : 8 * r + 3])
            draws = np.array(draws)
            props = E[tc].reshape(-1, 7)[:, :3]
            prop = props[np.argmin(np.linalg.norm(props - A[tc, 8 * r : 8 * r + 3], axis=1))]
            rows[r].append((A[tc, 8 * r + 2] - prop[2], draws[:, 2].mean() - prop[2],
                            draws.mean(0) - A[tc, 8 * r : 8 * r + 3], draws.std(0)))
    for r, rr in rows.items():
        data_dz, pred_dz, err, sd = (np.array([x[i] for x in rr]) for i in range(4))
        print(f"robot {'AB'[r]} ({len(rr)} closes): dataset dz {1000 * data_dz.mean():+.1f} mm, sampled mean dz "
              f"{1000 * pred_dz.mean():+.1f} mm; mean-minus-dataset xyz {np.round(1000 * err.mean(0), 1)} mm; "
              f"per-sample sd xyz {np.round(1000 * sd.mean(0), 1)} mm")
    policy.close()


if __name__ == "__main__":
    main()
