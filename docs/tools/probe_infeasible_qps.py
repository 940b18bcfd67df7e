"""Dump the velocity QPs proxsuite does not solve during an ``hclm-eval`` run, then check each with HiGHS.

    python docs/tools/probe_infeasible_qps.py --dump-dir /tmp/qpdump -- \
        --task packing --orientation nominal --policy POLICY --trials 1 --seed 1000 --locomotion legged \
        --no-qp-band-release --json

Saves the first 40 unsolved problems and every 200th after them (``QPProblem`` fields as ``.pkl``),
then, per saved problem: whether ``{x : lb <= x <= ub, l <= Cx <= u}`` is empty (an LP with zero
cost, ``scipy.optimize.linprog(method="highs")``: status 2 = infeasible), and, for every 8th,
which single constraint row and which single box axis, when removed, make it feasible (RESULTS
§3.12: the table barrier row against the base band on ``v_x``).
"""

from __future__ import annotations

import argparse
import glob
import pickle
import sys
from pathlib import Path

import numpy as np
from scipy.optimize import linprog


def _feasible(C, l, u, lb, ub) -> bool:  # noqa: E741
    A = np.vstack([C, -C])
    b = np.concatenate([u, -l])
    keep = np.isfinite(b)
    res = linprog(np.zeros(len(lb)), A_ub=A[keep], b_ub=b[keep], bounds=list(zip(lb, ub, strict=True)), method="highs")
    return res.status == 0


def dump(eval_args: list[str], out: Path) -> int:
    from hclm_lerobot.errors import SolverError
    from hclm_lerobot.scripts.eval import main
    from hclm_lerobot.wbc import qp as qpmod

    out.mkdir(parents=True, exist_ok=True)
    solve, count = qpmod.VelocityQP.solve, [0]

    def probed(self, problem):
        try:
            return solve(self, problem)
        except SolverError:
            count[0] += 1
            if count[0] <= 40 or count[0] % 200 == 0:
                with open(out / f"p{count[0]:05d}.pkl", "wb") as f:
                    pickle.dump({k: np.asarray(v) for k, v in problem._asdict().items()}, f)
            raise

    qpmod.VelocityQP.solve = probed
    rc = main(eval_args)
    print(f"unsolved velocity QPs: {count[0]}", file=sys.stderr)
    return rc


def _explain_barrier_row(p, r: int, cfg) -> None:
    """For a DCBF row ``2Δt dᵀv_xy >= −γ h`` (nonzero only on v_x, v_y; WholeBodyController._qp_barriers):
    the barrier value h [m²], the outward speed it demands, ``−γ h / (2Δt‖d‖)`` [m/s], the most the base
    band allows along ``d̂``, the band centre's (the filtered MPC reference) and what the MPC's own DCBF
    would demand, ``−γ_mpc h / (2 dt_mpc ‖d‖)`` (rates and steps from ``cfg``, the run's WBCConfig)."""
    tick_dt_s, gamma_qp = cfg.tick_dt_s, cfg.qp_dcbf_gamma_per_tick
    gamma_mpc, mpc_dt_s = cfg.mpc.gamma, cfg.mpc.dt_s
    row = p.C[r]
    if np.any(row[2:] != 0) or not np.any(row[:2] != 0):
        return
    d = row[:2] / (2 * tick_dt_s)
    dist, n = float(np.linalg.norm(d)), row[:2] / np.linalg.norm(row[:2])
    h = -float(p.l[r]) / gamma_qp
    demand = float(p.l[r]) / float(np.linalg.norm(row[:2]))
    band_max = float(sum(max(n[a] * p.lb[a], n[a] * p.ub[a]) for a in range(2)))
    centre = float(n @ (0.5 * (p.lb[:2] + p.ub[:2])))
    mpc = -gamma_mpc * h / (2 * mpc_dt_s * dist)
    print(f"    row {r}: h = {h:.4f} m², ‖d‖ = {dist:.3f} m; outward speed demanded {demand:.3f} m/s, "
          f"band max {band_max:.3f}, band centre {centre:.3f}, MPC DCBF would demand {mpc:.3f}")


def analyse(out: Path) -> None:
    from hclm_lerobot.wbc.controller import WBCConfig
    from hclm_lerobot.wbc.qp import QPProblem

    cfg = WBCConfig()  # hclm-eval's controller: no option of it changes these rates

    files = sorted(glob.glob(str(out / "*.pkl")))
    infeasible = 0
    for k, fn in enumerate(files):
        p = QPProblem(**pickle.loads(Path(fn).read_bytes()))
        ok = _feasible(p.C, p.l, p.u, p.lb, p.ub)
        infeasible += not ok
        if k % 8 == 0 and not ok:
            rows = [r for r in range(p.C.shape[0])
                    if _feasible(np.delete(p.C, r, 0), np.delete(p.l, r), np.delete(p.u, r), p.lb, p.ub)]
            axes = []
            for a in range(len(p.lb)):
                lb, ub = p.lb.copy(), p.ub.copy()
                lb[a], ub[a] = -1e3, 1e3
                if _feasible(p.C, p.l, p.u, lb, ub):
                    axes.append(a)
            print(f"{Path(fn).stem}: infeasible; removing row {rows} or freeing box axis {axes} makes it feasible")
            for r in rows:
                _explain_barrier_row(p, r, cfg)
    print(f"{infeasible} of {len(files)} saved problems infeasible (HiGHS)")


if __name__ == "__main__":
    argv = sys.argv[1:]
    split = argv.index("--") if "--" in argv else len(argv)
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dump-dir", type=Path, required=True)
    p.add_argument("--analyse-only", action="store_true")
    args = p.parse_args(argv[:split])
    if not args.analyse_only:
        dump(argv[split + 1:], args.dump_dir)
    analyse(args.dump_dir)
