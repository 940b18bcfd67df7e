"""Legged episodes are bit-reproducible: within a process and across processes.

Legged contact dynamics amplify any floating-point difference (a 1e-18 difference in one QP
solution grows to centimetres within seconds), so this checks the whole stack at once: layout
sampling, settling, MPC, QP (whose solution is re-solved on its active set by LAPACK and
snapped to a grid, ``wbc/qp.py``), the walking policy and MuJoCo, through the grasp (~6.5 s) into
the carry. The subprocess runs the episode first in its process, the in-process run does not:
with the snap alone (no polish) the two parted at 8.6 s for this seed.
"""

import hashlib
import subprocess
import sys

import numpy as np

STEPS = 200  # 10 s at 20 Hz: approach, grasp, lift, into the carry
SEED = 1  # without the QP's active-set polish, its first episode in a process left the others at 8.6 s

_SCRIPT = f"""
import hashlib, numpy as np
from hclm_lerobot.tasks.session import Session, SessionConfig
s = Session(SessionConfig(task="carrying", locomotion="legged", render_cameras=False))
s.reset({SEED})
q = []
for _ in range({STEPS}):
    a = s.expert_action(); s.step(a.pos, a.quat, a.gripper); q.append(s.scene.data.qpos.copy())
print(hashlib.sha256(np.array(q).tobytes()).hexdigest())
"""


def _trajectory(session, seed: int) -> np.ndarray:
    session.reset(seed)
    q = []
    for _ in range(STEPS):
        a = session.expert_action()
        session.step(a.pos, a.quat, a.gripper)
        q.append(session.scene.data.qpos.copy())
    return np.array(q)


def test_legged_episode_is_bit_reproducible_within_and_across_processes():
    from hclm_lerobot.tasks.session import Session, SessionConfig

    session = Session(SessionConfig(task="carrying", locomotion="legged", render_cameras=False))
    first = _trajectory(session, SEED)
    other = _trajectory(session, 4)  # another episode in between: nothing carries over
    again = _trajectory(session, SEED)
    session.close()
    assert np.abs(first - other).max() > 1e-3  # a different seed is a different episode
    np.testing.assert_array_equal(first, again)
    out = subprocess.run([sys.executable, "-c", _SCRIPT], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == hashlib.sha256(first.tobytes()).hexdigest()
