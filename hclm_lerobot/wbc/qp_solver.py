"""The solver of the reactive velocity QP (:mod:`hclm_lerobot.wbc.qp`): proxsuite, warm-started,
its solution re-solved exactly on its active set, and the previous active set reused.

* :func:`polish_active_set`: with ``z`` proxsuite's duals, the active constraints give a KKT
  system solved by LAPACK (deterministic, unlike proxsuite's dense solve);
* :func:`active_set_solution`: the KKT point of a given box active set, accepted only where it is
  the optimum with room to spare;
* :class:`VelocityQP`: one reused proxsuite solver per robot; each solve first tries the previous
  solution's active set, then proxsuite + polish; :meth:`VelocityQP.solve_relaxed` is the
  always-feasible fallback (:func:`~hclm_lerobot.wbc.qp.relax_rows`).
"""

from __future__ import annotations

import functools

import numpy as np
import proxsuite
from scipy.linalg.lapack import dposv as _dposv

from hclm_lerobot.errors import SolverError
from hclm_lerobot.wbc.casadi_model import N_V
from hclm_lerobot.wbc.qp import QPProblem, VelocityQPConfig, relax_rows, row_violation

# Duals of magnitude up to this count as zero in the active-set polish: proxsuite leaves values down to
# 1e-46 on inactive bounds; those of active ones were >= 6.5e-6 over a legged carrying episode.
_DUAL_ZERO = 1e-15


def polish_active_set(problem: QPProblem, x: np.ndarray, z: np.ndarray, eps_abs: float) -> np.ndarray | None:
    """The exact minimiser on the active set of a solver's solution, or None where it does not check.

    With ``z`` proxsuite's duals (the rows of ``C`` first, then the box; ``z > 0``: the upper bound
    is active, ``z < 0``: the lower; ``|z| <= _DUAL_ZERO`` counts as inactive), the active
    constraints ``A ν = b`` (rows of ``C`` and of the identity at the bound their dual's sign
    names) give the KKT system::

        [H  Aᵀ] [ν]   [−g]
        [A  0 ] [λ] = [ b]

    solved by LAPACK (Cholesky on the free entries when only bounds are active, the usual case; LU
    on the whole system otherwise), which returns the same bits for the same inputs, unlike
    proxsuite. The result is returned only if it is the same optimum: finite,
    within ``10·eps_abs`` of every bound, with multipliers of the signs the active set assumed
    (``λ >= −10·eps_abs`` at upper, ``<= 10·eps_abs`` at lower bounds) and within 1e-6 of ``x``.
    A singular system (dependent active rows) or a failed check returns None.
    """
    nu, _ = _polish(problem, x, z, eps_abs)
    return nu


def _polish(
    problem: QPProblem, x: np.ndarray, z: np.ndarray, eps_abs: float
) -> tuple[np.ndarray | None, tuple[tuple[int, bool], ...] | None]:
    """:func:`polish_active_set` and the active box set it used (None when rows were active)."""
    n_in = problem.C.shape[0]
    tol = 10.0 * eps_abs
    zl = z.tolist()
    if n_in and any(abs(v) > _DUAL_ZERO for v in zl[:n_in]):
        z_box = z[n_in:]
        return _polish_with_rows(problem, x, z, np.abs(z_box) > _DUAL_ZERO, z_box > 0.0, tol), None
    z_box = zl[n_in:]
    signs = tuple((k, z_box[k] > 0.0) for k in range(len(z_box)) if abs(z_box[k]) > _DUAL_ZERO)
    nu, grad = _box_kkt(problem, signs)
    if nu is None or any((-grad[k] if is_up else grad[k]) < -tol for k, is_up in signs):
        return None, signs
    if not _primal_ok(problem, nu, x, tol):
        return None, signs
    return nu, signs


def _box_kkt(problem: QPProblem, signs: tuple[tuple[int, bool], ...]) -> tuple[np.ndarray | None, list[float]]:
    """The minimiser with the box entries ``signs`` ((index, at upper bound), ...) fixed at their
    bounds, and the gradient ``Hν + g`` there (whose negation at B is the bound multipliers).

    Fixing the active entries B leaves ``H_FF ν_F = −g_F − H_FB ν_B`` for the free ones F,
    written as one symmetric positive definite system (rows and columns of B replaced by the
    identity) for LAPACK's Cholesky solve. ``(None, [])`` if the factorisation fails.
    """
    H, g = problem.H, problem.g
    on, up, keep, eye_on = _box_pattern(signs, H.shape[0])
    nu_b = np.where(on, np.where(up, problem.ub, problem.lb), 0.0)
    K = np.where(keep, H, eye_on)
    rhs = np.where(on, nu_b, -g - H @ nu_b)
    _, nu, info = _dposv(K, rhs)
    if info != 0:
        return None, []
    nu = np.where(on, nu_b, nu)
    return nu, (H @ nu + g).tolist()


def active_set_solution(problem: QPProblem, signs: tuple[tuple[int, bool], ...], margin: float) -> np.ndarray | None:
    """The minimiser of ``problem`` if ``signs`` (a box active set, as :func:`polish_active_set` forms
    it) is its active set with room to spare, else None.

    With B fixed at its bounds (:func:`_box_kkt`) the point is the optimum if it is strictly
    feasible off B — every free entry at least ``margin`` inside its bounds, every row at least
    ``margin`` inside its interval — and every multiplier of B is at least ``margin`` of the
    sign its bound needs (the KKT conditions, kept away from degeneracy, where a solver could
    see another active set).
    """
    nu, grad = _box_kkt(problem, signs)
    if nu is None or any((-grad[k] if is_up else grad[k]) < margin for k, is_up in signs):
        return None
    on = _box_pattern(signs, problem.H.shape[0])[0]
    slack = np.minimum(nu - problem.lb, problem.ub - nu)
    if not (np.where(on, np.inf, slack).min() >= margin):  # False for NaN too
        return None
    if problem.C.shape[0]:
        c_nu = problem.C @ nu
        if not (np.minimum(c_nu - problem.l, problem.u - c_nu).min() >= margin):
            return None
    return nu


@functools.lru_cache(maxsize=256)
def _box_pattern(signs: tuple[tuple[int, bool], ...], n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Masks of one active box set ``signs`` ((index, at upper bound), ...) of ``n`` variables:
    ``on`` (n,) active, ``up`` (n,) at the upper bound, ``keep`` (n, n) the entries of ``H`` outside
    the active rows and columns, ``eye_on`` (n, n) the identity on the active diagonal (read-only)."""
    on = np.zeros(n, dtype=bool)
    up = np.zeros(n, dtype=bool)
    for k, is_up in signs:
        on[k], up[k] = True, is_up
    keep = ~(on[:, None] | on[None, :])
    eye_on = np.diag(on.astype(float))
    for arr in (on, up, keep, eye_on):
        arr.setflags(write=False)
    return on, up, keep, eye_on


def _primal_ok(problem: QPProblem, nu: np.ndarray, x: np.ndarray, tol: float) -> bool:
    """``nu`` finite, within ``tol`` of every bound and within 1e-6 of the solver's ``x`` (NaN fails)."""
    box = np.maximum(problem.lb - nu, nu - problem.ub).max()
    near = np.abs(nu - x).max()
    if problem.C.shape[0]:
        Cnu = problem.C @ nu
        box = max(box, np.maximum(problem.l - Cnu, Cnu - problem.u).max())
    return bool(box <= tol and near <= 1e-6)


def _polish_with_rows(
    problem: QPProblem, x: np.ndarray, z: np.ndarray, on_box: np.ndarray, up_box: np.ndarray, tol: float
) -> np.ndarray | None:
    """:func:`polish_active_set` when rows of ``C`` are active too: the full KKT system, LU-solved
    (``on_box`` / ``up_box``: the box's active and upper-bound masks, as the caller derived them)."""
    n = problem.H.shape[0]
    z_in = z[: problem.C.shape[0]]
    on_in, up_in = np.abs(z_in) > _DUAL_ZERO, z_in > 0.0
    A = np.concatenate((problem.C[on_in], np.eye(n)[on_box]))
    b = np.concatenate((np.where(up_in, problem.u, problem.l)[on_in], np.where(up_box, problem.ub, problem.lb)[on_box]))
    m = A.shape[0]
    K = np.zeros((n + m, n + m))
    K[:n, :n] = problem.H
    K[:n, n:] = A.T
    K[n:, :n] = A
    try:
        sol = np.linalg.solve(K, np.concatenate((-problem.g, b)))
    except np.linalg.LinAlgError:
        return None
    nu, lam = sol[:n], sol[n:]
    upper = np.concatenate((up_in[on_in], up_box[on_box]))
    if (np.where(upper, lam, -lam) < -tol).any() or not _primal_ok(problem, nu, x, tol):
        return None
    return nu


_SNAP = 2.0**36  # 1 / the grid the QP solution is snapped to (see VelocityQP.solve)
# Room [ν units; multiplier units] by which the previous active set must hold to be reused
# (VelocityQP.solve): proxsuite's duals of active bounds were >= 6.5e-6 over a legged episode.
ACTIVE_SET_MARGIN = 1e-6


def _new_solver(p: QPProblem, cfg: VelocityQPConfig) -> proxsuite.proxqp.dense.QP:
    """A proxsuite dense solver initialised on ``p`` (any dimension; box constraints on)."""
    n_in = p.C.shape[0]
    qp = proxsuite.proxqp.dense.QP(p.H.shape[0], 0, n_in, True)
    qp.settings.eps_abs = cfg.eps_abs
    qp.settings.eps_rel = 0.0
    qp.settings.max_iter = cfg.max_iter
    qp.settings.verbose = False
    # proxsuite 0.8's infeasibility test flags feasible problems (seen on ~3% of random
    # velocity QPs) and misses real infeasibility; it is switched off: an infeasible problem
    # runs into max_iter and is reported as not solved.
    qp.settings.eps_primal_inf = 0.0
    qp.settings.eps_dual_inf = 0.0
    # Stop on the duality gap too: primal/dual residuals alone stop ~1e-4 short of the
    # optimum when bounds are active.
    qp.settings.check_duality_gap = True
    qp.settings.eps_duality_gap_abs = cfg.eps_abs
    qp.settings.eps_duality_gap_rel = 0.0
    qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
    C, l, u = (p.C, p.l, p.u) if n_in else (None, None, None)  # noqa: E741
    qp.init(p.H, p.g, None, None, C, l, u, p.lb, p.ub)
    return qp


class VelocityQP:
    """Solves :class:`QPProblem` s with one reused ``proxsuite.proxqp.dense.QP`` (box constraints).

    The solver object is initialised on the first :meth:`solve` (and again whenever the number of
    constraint rows changes or after a failure); later calls ``update`` the matrices and start
    from the previous primal-dual solution (``WARM_START_WITH_PREVIOUS_RESULT``).
    """

    def __init__(self, cfg: VelocityQPConfig | None = None) -> None:
        self.cfg = cfg if cfg is not None else VelocityQPConfig()
        self._qp: proxsuite.proxqp.dense.QP | None = None
        self._n_in = -1
        self._signs: tuple[tuple[int, bool], ...] | None = None  # the last solution's active box set
        self.polished = False  # whether the last solve's result came from the active-set polish
        self.reused_active_set = False  # whether it came from the previous solve's active set

    def reset(self) -> None:
        """Forget the solver object, its warm start and the last active set (the next solve is cold)."""
        self._qp = None
        self._n_in = -1
        self._signs = None

    def _init(self, p: QPProblem) -> None:
        self._qp, self._n_in = _new_solver(p, self.cfg), p.C.shape[0]

    def solve(self, problem: QPProblem) -> np.ndarray:
        """Return ν (12,) minimising ``problem``; raises :class:`SolverError` if it is not solved.

        The result is clipped into ``[lb, ub]`` (removes the solver's ``eps_abs`` overshoot).

        The active set of the previous solution is tried first (:func:`active_set_solution`,
        margin :data:`ACTIVE_SET_MARGIN`): where it still holds with room to spare, its KKT point
        is the optimum — the point the polish of proxsuite's solution gives, since both solve the
        same system — and proxsuite is not called (most ticks: the set changes when a bound or
        the band starts or stops binding).
        """
        self.reused_active_set = False
        if self._signs is not None and problem.C.shape[0] == self._n_in:
            nu = active_set_solution(problem, self._signs, ACTIVE_SET_MARGIN)
            if nu is not None:
                self.polished = self.reused_active_set = True
                return self._snap(problem, nu)
        if self._qp is None or problem.C.shape[0] != self._n_in:
            self._init(problem)
        else:
            n_in = self._n_in
            self._qp.update(
                H=problem.H,
                g=problem.g,
                C=problem.C if n_in else None,
                l=problem.l if n_in else None,
                u=problem.u if n_in else None,
                l_box=problem.lb,
                u_box=problem.ub,
                # Keep the equilibration computed at init: recomputing it costs more than the
                # solve, and the stopping test is on the unscaled residuals and duality gap, so
                # the accuracy does not depend on it (it only conditions the iterations).
                update_preconditioner=False,
                # Restart the proximal parameters: proxsuite keeps the last solve's (tiny) mu_in,
                # with which a warm start can be wrongly declared primal infeasible.
                mu_in=self._qp.settings.default_mu_in,
                rho=self._qp.settings.default_rho,
            )
        assert self._qp is not None
        self._qp.solve()
        status = self._qp.results.info.status
        nu = np.array(self._qp.results.x, dtype=float)
        if status != proxsuite.proxqp.PROXQP_SOLVED or nu.shape != (N_V,) or not np.isfinite(nu).all():
            self.reset()
            raise SolverError(f"velocity QP not solved (status {status}); the controller should hold this tick")
        # proxsuite's dense solve is not a deterministic function of its inputs: the same problem
        # in a fresh solver object returns results differing in the last bits (~1e-15; in about a
        # third of the solves of a legged episode), and legged contact dynamics amplify that to
        # centimetres within seconds. The active-set polish re-solves the KKT system of the
        # constraints proxsuite found active with LAPACK (deterministic), so the result depends on
        # proxsuite only through which constraints are active; the 2^-36 snap (1.5e-11, below
        # eps_abs) stays for the fallback path.
        return self._finish(problem, nu, np.asarray(self._qp.results.z, dtype=float))

    def _finish(self, problem: QPProblem, x: np.ndarray, z: np.ndarray, keep_active_set: bool = True) -> np.ndarray:
        """Polish (if it checks), snap to the 2^-36 grid and clip into ``[lb, ub]``; with
        ``keep_active_set`` the polished point's box active set is kept for the next solve."""
        polished, signs = _polish(problem, x, z, self.cfg.eps_abs)
        self.polished = polished is not None
        if keep_active_set:
            self._signs = signs if polished is not None else None
        if polished is not None:
            x = polished
        return self._snap(problem, x)

    @staticmethod
    def _snap(problem: QPProblem, x: np.ndarray) -> np.ndarray:
        """``x`` on the 2^-36 grid, clipped into ``[lb, ub]``."""
        x = np.round(x * _SNAP) / _SNAP
        return np.minimum(np.maximum(x, problem.lb, out=x), problem.ub, out=x)  # clip into [lb, ub]

    def solve_relaxed(self, problem: QPProblem) -> tuple[np.ndarray, float]:
        """``(ν, violation)`` of the row-relaxed problem (:func:`relax_rows`, ρ = ``cfg.relax_penalty``).

        The fallback for a problem :meth:`solve` could not solve (infeasible rows, e.g. two barriers
        and the speed limits at odds): the box stays hard, the rows are violated by the least
        (weighted) amount, ``violation`` is :func:`row_violation` of the returned ν. A cold solver
        of its own is used (the warm-started one is untouched) and its result is polished like
        :meth:`solve`'s. Raises :class:`SolverError` if even this is not solved.
        """
        relaxed = relax_rows(problem, self.cfg.relax_penalty)
        qp = _new_solver(relaxed, self.cfg)
        qp.solve()
        x = np.array(qp.results.x, dtype=float)
        if qp.results.info.status != proxsuite.proxqp.PROXQP_SOLVED or x.shape != (relaxed.H.shape[0],) or not np.isfinite(x).all():
            raise SolverError(f"relaxed velocity QP not solved (status {qp.results.info.status})")
        nu = self._finish(relaxed, x, np.asarray(qp.results.z, dtype=float), keep_active_set=False)[:N_V].copy()
        return nu, row_violation(problem, nu)
