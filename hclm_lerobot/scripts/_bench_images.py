"""``hclm-bench`` section *images*: what the wrist cameras see, compared across arenas and revisions.

1. :func:`record_states` runs the legged scripted expert on one episode and keeps the simulator
   state (``qpos``, ``qvel``, mocap poses, the static bodies' poses the layout sets) every
   ``every`` steps.
2. :func:`render_states` puts each state into a fresh :class:`DualRobotScene` of an arena
   (``mj_forward``) and renders both wrist cameras. This file also runs as a script
   (``_bench_images.py STATES ARENA OUT``, through ``runpy``) with ``PYTHONPATH`` at another revision's tree,
   so the same states are rendered by that revision's code; it uses only the scene API both share.
3. :func:`compare` gives ``PSNR = 10 log10(255² / MSE)`` over all pixels of all images, the
   smallest per-image PSNR and the mean absolute difference [grey levels of 255].

Figures: ``wrist_arena_mean_abs_diff`` (the same states rendered in the kitchen and in the
warehouse, this tree) and, with ``--against``, ``wrist_images_against`` (this tree's kitchen images
against the revision's).
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

STATE_KEYS = ("qpos", "qvel", "mocap_pos", "mocap_quat", "body_pos", "body_quat")


def record_states(task: str, seed: int, every: int, max_steps: int | None, path: Path) -> dict:
    """One legged expert episode of ``task``; every ``every``-th step's state saved to ``path`` (.npz)."""
    from hclm_lerobot.tasks.session import Session, SessionConfig

    session = Session(SessionConfig(task=task, seed=seed, locomotion="legged", render_cameras=False))
    session.reset(seed)
    m, d = session.scene.model, session.scene.data
    states: dict[str, np.ndarray] = {}
    step = n = 0
    while not session.outcome.done and (max_steps is None or step < max_steps):
        action = session.expert_action()
        session.step(action.pos, action.quat, action.gripper)
        if step % every == 0:
            values = (d.qpos, d.qvel, d.mocap_pos, d.mocap_quat, m.body_pos, m.body_quat)
            states.update({f"{key}_{n}": np.array(v) for key, v in zip(STATE_KEYS, values, strict=True)})
            n += 1
        step += 1
    np.savez(path, n=n, **states)
    info = {"task": task, "seed": seed, "steps": step, "frames": n, "success": bool(session.outcome.success)}
    session.close()
    return info


def render_states(states_path: Path, arena: str, out_path: Path) -> None:
    """Both wrist images of every saved state in ``arena`` -> ``out_path`` (.npy, (n, 2, h, w, 3) uint8)."""
    import mujoco

    from hclm_lerobot.sim.scene import DualRobotScene, SceneConfig

    z = np.load(states_path)
    scene = DualRobotScene(SceneConfig(arena=arena))
    m, d = scene.model, scene.data
    images = []
    for k in range(int(z["n"])):
        d.qpos[:], d.qvel[:] = z[f"qpos_{k}"], z[f"qvel_{k}"]
        d.mocap_pos[:], d.mocap_quat[:] = z[f"mocap_pos_{k}"], z[f"mocap_quat_{k}"]
        m.body_pos[:], m.body_quat[:] = z[f"body_pos_{k}"], z[f"body_quat_{k}"]
        mujoco.mj_forward(m, d)
        both = scene.render_wrists() if hasattr(scene, "render_wrists") else (scene.render_wrist(0), scene.render_wrist(1))
        images.append(np.stack(both))
    scene.close()
    np.save(out_path, np.stack(images))


def compare(a: np.ndarray, b: np.ndarray) -> dict:
    """PSNR [dB] over all pixels, the smallest per-image PSNR, mean and max absolute difference."""
    if a.shape != b.shape:
        raise ValueError(f"image stacks differ in shape: {a.shape} vs {b.shape}")
    x, y = a.astype(np.float64), b.astype(np.float64)

    def psnr(mse: float) -> float:
        return float("inf") if mse == 0 else 10.0 * np.log10(255.0**2 / mse)

    per_image = [psnr(float(np.mean((p - q) ** 2))) for p, q in zip(x.reshape(-1, *x.shape[-3:]), y.reshape(-1, *y.shape[-3:]))]
    return {"psnr_db": round(psnr(float(np.mean((x - y) ** 2))), 2), "min_image_psnr_db": round(min(per_image), 2),
            "mean_abs_diff": round(float(np.abs(x - y).mean()), 3), "max_abs_diff": int(np.abs(x - y).max()),
            "images": int(np.prod(x.shape[:-3]))}


def _render_in(tree: Path | None, states: Path, arena: str, out: Path) -> np.ndarray:
    """Render with this process's code (``tree`` None) or in a subprocess with ``PYTHONPATH=tree``."""
    if tree is None:
        render_states(states, arena, out)
    else:
        import os

        env = {**os.environ, "PYTHONPATH": str(tree)}
        script = "import runpy, sys; sys.argv = sys.argv[1:]; runpy.run_path(sys.argv[0], run_name='__main__')"
        subprocess.run([sys.executable, "-c", script, str(Path(__file__).resolve()), str(states), arena, str(out)], env=env,
                       check=True, cwd=tree)
    return np.load(out)


def bench_images(every: int, max_steps: int | None, against_tree: Path | None = None, task: str = "handover_kitchen",
                 seed: int = 0) -> dict:
    with tempfile.TemporaryDirectory(prefix="hclm_bench_img_") as tmp:
        states = Path(tmp) / "states.npz"
        info = record_states(task, seed, every, max_steps, states)
        kitchen = _render_in(None, states, "kitchen", Path(tmp) / "kitchen.npy")
        warehouse = _render_in(None, states, "warehouse", Path(tmp) / "warehouse.npy")
        out = {"wrist_arena_mean_abs_diff": compare(kitchen, warehouse)["mean_abs_diff"], "wrist_images": info}
        if against_tree is not None:
            other = _render_in(against_tree, states, "kitchen", Path(tmp) / "other_kitchen.npy")
            out["wrist_images_against"] = compare(other, kitchen)
    return out


if __name__ == "__main__":
    render_states(Path(sys.argv[1]), sys.argv[2], Path(sys.argv[3]))
