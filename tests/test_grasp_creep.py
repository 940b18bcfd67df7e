"""A held container must not creep out of a jittering grip far inside the friction cone.

MuJoCo's soft friction lets a contact slip at a rate that grows with the constraint's time
constant τ (the slip velocity is ∝ τ·R·f for a load f well inside the cone). Packing's container
hangs 0.11 m off its handle; with MuJoCo's default contact mix (τ ≈ 12 ms between the 4 ms pads
and a 20 ms prop) a grip whose target jitters by 2 mm per 50 ms step (a diffusion policy's hold)
lets the handle slide along the pads at ≈ 1 mm/s on the legged robots, and A drops the container
30–50 s into an episode (docs/RESULTS.md §2.4). The handle's contacts use τ = 2 ms
(``arena.CONTAINER_HANDLE_SOLREF``). Checked here on the ideal base (no gait), 10 s of jitter: the
in-plane slip (along the pads and along the handle; the squeeze axis is the finger servos'
compliance, not slip) stays under 2 mm, and the default mix, set on the same model, slips over
3× as far.
"""

from __future__ import annotations

import numpy as np

from hclm_lerobot.tasks.session import Session, SessionConfig

HOLD_S = 10.0
JITTER_M = 0.002


def _jittered_hold_slip(default_mix: bool) -> float:
    """In-plane slip [m] of the handle in A's gripper after HOLD_S of jittered hold at P."""
    s = Session(SessionConfig(task="packing", locomotion="ideal", render_cameras=False))
    m, d = s.scene.model, s.scene.data
    if default_mix:  # the handle as every other prop geom: default solref / solimp, equal mix weight
        g = m.geom("container_handle").id
        m.geom_solref[g] = (0.02, 1.0)
        m.geom_solimp[g][:3] = (0.9, 0.95, 0.001)
        m.geom_solmix[g] = 1.0
    s.reset(3)
    handle, gripper = m.geom("container_handle").id, s.scene.robots[0].gripper_body

    def handle_in_gripper() -> np.ndarray:
        R, p = d.xmat[gripper].reshape(3, 3), d.xpos[gripper]
        return R.T @ (d.geom_xpos[handle] - p)

    while s.expert.segment.name != "B_over":  # A holds the container at P
        act = s.expert_action()
        s.step(act.pos, act.quat, act.gripper)
    h0, t0 = handle_in_gripper(), s.time_s
    rng = np.random.default_rng(0)
    while s.time_s < t0 + HOLD_S:
        pos = act.pos.copy()
        pos[0] += rng.normal(0.0, JITTER_M, 3)
        s.step(pos, act.quat, act.gripper)
    assert not s.outcome.done and s.scene.grasping(0, "container")
    dx, _, dz = handle_in_gripper() - h0
    s.close()
    return float(np.hypot(dx, dz))


def test_held_container_does_not_creep_out_of_a_jittering_grip():
    stiff, default = _jittered_hold_slip(False), _jittered_hold_slip(True)
    assert stiff < 0.002, stiff
    assert default > 3 * stiff, (default, stiff)
