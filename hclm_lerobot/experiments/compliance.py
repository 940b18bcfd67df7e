"""``hclm-experiment compliance``: uncoordinated reference drift while both grippers hold the object.

In each task's shared-object segment (:data:`COMPLIANCE_CASES`: the handover exchange, the carry)
a :class:`~hclm_lerobot.tasks.perturbations.ReferenceDrift` pulls the two arms' references apart;
the episode runs with and without the cooperative admittance. The internal force ``‖f_int‖`` over
time (``compliance_internal_force.png``) and its peak show what the admittance absorbs.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path

from hclm_lerobot.errors import ConfigError
from hclm_lerobot.experiments.common import RunOptions, write_json
from hclm_lerobot.tasks.perturbations import ReferenceDrift
from hclm_lerobot.tasks.session import Session, SessionConfig
from hclm_lerobot.viz import plots
from hclm_lerobot.wbc.controller import WBCConfig

__all__ = ["COMPLIANCE_CASES", "ComplianceStudy", "compliance_trial", "run", "run_drifted_expert"]

COMPLIANCE_CASES = {
    # task: (segment during which both hold the object, drift duration [s])
    "carrying": ("carry", 4.0),
    "handover_kitchen": ("B_close", 0.8),
}
QUICK_TASKS = ("carrying",)


@dataclass(frozen=True)
class ComplianceStudy:
    """``drift_rate_m_s`` per arm; ``servo_kp_scale`` / ``servo_kv_scale``: the arm servos' stiffness
    and damping scales while the chain is closed (None: the controller's,
    ``WBCConfig.closed_chain_servo_kp_scale`` / ``_kv_scale``; 1: the nominal servos)."""

    output_dir: Path
    seed: int = 0
    options: RunOptions = RunOptions()
    drift_rate_m_s: float = 0.03
    servo_kp_scale: float | None = None
    servo_kv_scale: float | None = None
    quick: bool = False

    def __post_init__(self) -> None:
        if not self.drift_rate_m_s > 0:
            raise ConfigError(f"{self.drift_rate_m_s=} must be > 0 m/s.")
        self.wbc()  # validates the servo scales

    def wbc(self) -> WBCConfig:
        wbc = self.options.wbc()
        if self.servo_kp_scale is not None:
            wbc = replace(wbc, closed_chain_servo_kp_scale=self.servo_kp_scale)
        if self.servo_kv_scale is not None:
            wbc = replace(wbc, closed_chain_servo_kv_scale=self.servo_kv_scale)
        return wbc


def run_drifted_expert(session: Session, task: str, rate_m_s: float, on_step=None) -> None:
    """Run ``session`` (already reset) by its expert to the episode's end, attaching a
    :class:`~hclm_lerobot.tasks.perturbations.ReferenceDrift` of ``rate_m_s`` when the expert enters
    ``task``'s shared-object segment (``COMPLIANCE_CASES``); ``on_step()`` after every step."""
    segment, duration = COMPLIANCE_CASES[task]
    drift_started = False
    while not session.outcome.done:
        if not drift_started and session.expert.segment.name == segment:
            drift = ReferenceDrift(rate_m_s=rate_m_s, start_s=session.time_s, duration_s=duration)
            drift.attach(session)
            session.perturbations.append(drift)
            drift_started = True
        act = session.expert_action()
        session.step(act.pos, act.quat, act.gripper)
        if on_step is not None:
            on_step()


def compliance_trial(task: str, admittance: bool, seed: int, rate_m_s: float, locomotion: str,
                     wbc: WBCConfig | None = None) -> dict:
    """One expert episode of ``task`` with reference drift in its shared-object segment; ``wbc``: a
    :class:`~hclm_lerobot.wbc.controller.WBCConfig` (None: the default)."""
    session = Session(SessionConfig(task=task, locomotion=locomotion, render_cameras=False, admittance=admittance, wbc=wbc))
    session.reset(seed)
    t, f = [], []

    def record() -> None:
        t.append(session.time_s)
        f.append(session.controller.internal_force_now())

    run_drifted_expert(session, task, rate_m_s, on_step=record)
    out = {
        "task": task, "admittance": admittance, "success": bool(session.outcome.success),
        "failure": session.outcome.reason, "peak_internal_force_n": float(max(f)), "t": t, "f_int_n": f,
    }
    session.close()
    return out


def _trial(study: ComplianceStudy, wbc: WBCConfig, case: tuple[str, bool]) -> dict:
    task, admittance = case
    return compliance_trial(task, admittance, study.seed, study.drift_rate_m_s, study.options.locomotion, wbc=wbc)


def run(study: ComplianceStudy) -> dict:
    """Peak ‖f_int‖ with and without admittance, per task; the figure and ``compliance.json``."""
    tasks = QUICK_TASKS if study.quick else tuple(COMPLIANCE_CASES)
    wbc = study.wbc()
    cases = [(task, adm) for task in tasks for adm in (True, False)]
    runs = list(study.options.map(partial(_trial, study, wbc), cases))
    panels = {task: [(r["t"], r["f_int_n"], ("with" if r["admittance"] else "without") + " admittance")
                     for r in runs if r["task"] == task] for task in tasks}
    figure = plots.compliance_internal_force(panels, f"drift {study.drift_rate_m_s * 100:.0f} cm/s",
                                             study.output_dir / "compliance_internal_force.png")
    keys = ("task", "admittance", "success", "failure", "peak_internal_force_n")
    summary = {
        "experiment": "compliance", "locomotion": study.options.locomotion, "seed": study.seed,
        "drift_rate_m_s": study.drift_rate_m_s, "closed_chain_servo_kp_scale": wbc.closed_chain_servo_kp_scale,
        "closed_chain_servo_kv_scale": wbc.closed_chain_servo_kv_scale,
        "admittance_damping_n_s_per_m": wbc.admittance.damping_n_s_per_m,
        "runs": [{k: r[k] for k in keys} for r in runs],
        "figures": [figure],
    }
    write_json(study.output_dir / "compliance.json", summary)
    return summary
