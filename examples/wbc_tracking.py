"""The legged whole-body controller tracking a moving end-effector target.

Both Go2 + ARX5 robots stand in an empty kitchen. Each end-effector target slides forward at
``--speed`` m/s (so the legs must walk to keep up) while it sways sideways and up/down on a sine.
The 20 Hz targets go through the 100 Hz :class:`~hclm_lerobot.wbc.controller.WholeBodyController`
(MPC -> QP -> walking policy + arm servos) on MuJoCo physics; after every 50 ms period the
position error ``|p_ee - p*|`` of each arm is measured against the target of that period.

Run:
    python examples/wbc_tracking.py              # 6 s of simulated time (about a minute on a CPU)
    python examples/wbc_tracking.py --tiny       # 1 s, what the test runs

The last stdout line is one JSON object: the median / 95th-percentile / final tracking error [m]
(after the first second, the walking policy's start-up), how far each base walked [m], and
whether a robot fell.
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from hclm_lerobot.sim.scene import DualRobotScene
from hclm_lerobot.wbc.controller import WBCConfig, WholeBodyController
from hclm_lerobot.wbc.locomotion import LocomotionConfig

STARTS = ((0.0, 0.0, 0.0), (0.0, 1.5, 0.0))  # (x, y, yaw) of each base [m, rad]: side by side, facing +x
SWAY_M, SWAY_HZ = 0.05, 0.5  # amplitude and frequency of the target's lateral / vertical sine
WARMUP_S = 1.0  # errors before this are the walking policy's start-up, left out of the statistics


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=6.0, help="simulated time [s]")
    p.add_argument("--speed", type=float, default=0.2, help="forward speed of the targets [m/s]")
    p.add_argument("--tiny", action="store_true", help="1 s of simulated time (for tests)")
    args = p.parse_args()
    seconds = 1.0 if args.tiny else args.seconds

    scene = DualRobotScene()
    scene.reset(STARTS)
    cfg = WBCConfig(locomotion=LocomotionConfig(mode="legged"))
    ctrl = WholeBodyController(scene, cfg)
    for _ in range(50):  # 0.5 s standing, holding the start poses
        ctrl.tick()

    p0 = np.array([scene.ee_pose(i)[0] for i in range(2)])
    q0 = np.array([scene.ee_pose(i)[1] for i in range(2)])
    closed = np.zeros(2)  # grippers stay open
    errors, times = [], []
    wall = time.perf_counter()
    for k in range(round(seconds / cfg.waypoint_dt_s)):
        t = (k + 1) * cfg.waypoint_dt_s
        phase = 2 * np.pi * SWAY_HZ * t
        target = p0 + np.array([args.speed * t, SWAY_M * np.sin(phase), SWAY_M * np.sin(2 * phase)])
        ctrl.set_targets(target, q0, closed)
        ctrl.run_waypoint()
        ee = np.array([scene.ee_pose(i)[0] for i in range(2)])
        errors.append(np.linalg.norm(ee - target, axis=1))
        times.append(t)
    wall = time.perf_counter() - wall

    err = np.array(errors)[np.array(times) > min(WARMUP_S, seconds / 2)]
    result = {
        "sim_seconds": round(seconds, 3),
        "wall_seconds": round(wall, 2),
        "target_speed_m_s": args.speed,
        "tracking_error_median_m": round(float(np.median(err)), 4),
        "tracking_error_p95_m": round(float(np.percentile(err, 95)), 4),
        "tracking_error_final_m": [round(float(e), 4) for e in errors[-1]],
        "base_forward_m": [round(float(scene.base_pose(i)[0][0] - STARTS[i][0]), 3) for i in range(2)],
        "target_forward_m": round(args.speed * seconds, 3),
        "fallen": [bool(scene.fallen(i)) for i in range(2)],
        "qp_failures": int(ctrl.stats["qp_failures"]),
    }
    scene.close()
    print(f"tracking error: median {result['tracking_error_median_m'] * 100:.1f} cm, "
          f"p95 {result['tracking_error_p95_m'] * 100:.1f} cm over {seconds:.1f} s")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
