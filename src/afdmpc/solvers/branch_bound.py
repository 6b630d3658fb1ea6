"""Spatial branch and bound over the input polytope, bounded by the relaxation (14).

The discrimination problem of :mod:`afdmpc.solvers.problem` (the common form of eqs. (11)-(13)
of Cheong and Manchester) is nonconvex; its relaxation (14) gives a certified lower bound that
is loose where the relaxed matrix ``U`` is far from rank one.  This module closes that gap by
splitting the feasible set and bounding each piece by the relaxation of the restricted problem.

A node is the problem restricted by *slabs* ``lo_d <= w_d'u <= hi_d``.  Each slab is one more
row of the polytope, ``|a'u + b| <= 1`` with ``a = 2 w / (hi - lo)`` and ``b = -(hi + lo) /
(hi - lo)``, so the restricted problem is again a :class:`DiscriminationProblem` and
:func:`~afdmpc.solvers.sdp.relax` applies unchanged.  In the lifted form that row reads
``w'(U - u u')w <= (hi - w'u)(w'u - lo)``: the spread of ``U`` along ``w`` (what makes the
relaxation loose) shrinks with the width of the slab and vanishes at its ends, so splitting at
the relaxed point ``w'phi`` cuts the parent's ``U`` off in both children.

Each node is bounded by the certified ``lower_bound`` of its relaxation (an infeasible
relaxation prunes the node); its upper bounds come from the node's relaxed matrix: a few lines
of Algorithm 1 (:func:`~afdmpc.solvers.randomization.randomize`) and the convex-concave
refinement (:class:`~afdmpc.solvers.refine.Refiner`) of the best, both on the *unrestricted*
problem, so every point found is feasible for it (and checked).  Before the first node, the
refinement also runs from the best few vertices of the input box that switch a few times over
the horizon (:func:`~afdmpc.solvers.multistart.multi_start`, ``vertex_starts``): on the example
that alone finds the global optimum of the loose steps, and a good incumbent prunes nodes.
Nodes are taken best first (lowest bound).  The direction of a split (``branching``):

``"eigen"`` (the default)
    the leading eigenvector of ``P^{1/2} (U - phi phi') P^{1/2}`` mapped back by ``P^{1/2}``,
    with ``P`` the negative part of ``Q_J - sum_k mu_k P_k`` (``mu`` the relaxation's
    multipliers of the epigraph rows, which sum to one): the direction along which the spread
    of ``U`` costs the most bound.  (The single active term's ``P`` instead is a poor guide:
    at the example several terms are active at once and the last one has ``P = 0``.)
``"coordinate"``
    the coordinate ``i`` with the largest ``(U_ii - phi_i^2) P_ii``:
    the classical rule, convergent in the limit (every width shrinks); ``P`` as above.

An eigen direction whose slab is already narrower than 1% of its range is not split again; the
coordinates are split then, so the widths keep shrinking and the search converges.

The range ``[lo, hi]`` of ``w'u`` at a node is the intersection of its slabs along ``w`` (when
the parent split along the same direction) with the range over the bounding box of the
polytope (computed once; :func:`~afdmpc.solvers.global_.variable_bounds`).

The search never returns a point worse than the incumbent, stops at the deadline (an absolute
``time.perf_counter()`` value) or when the relative gap between the best point and the lowest
open bound is at most ``gap``, and reports that bound (a certified lower bound of the global
optimum: every part of the feasible set lies in an open node or in a pruned one).
"""

from __future__ import annotations

import heapq
import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import SettingsError
from ..settings import number_setting
from .problem import DiscriminationProblem, QuadraticTerms, SolveStatus
from .randomization import LineData, objective_value, randomize, violation_value
from .refine import Refiner
from .sdp import SDPSolution, SDPStatus, relax, solve_sdp

__all__ = ["BranchBoundSettings", "BranchBoundResult", "branch_and_bound", "warm_up", "BRANCHING_RULES"]

BRANCHING_RULES = ("eigen", "coordinate")
#: Largest constraint violation of a point the search accepts (that of ``solve_discrimination``).
_FEASIBILITY_TOL = 1e-7
#: Slabs narrower than this fraction of the direction's range over the bounding box are not split.
_MIN_WIDTH = 1e-6
#: Directions with a cosine above this are taken as the same (the slab along it is narrowed).
_PARALLEL = 0.995
#: An eigen direction whose slab is narrower than this fraction of its range is not split again.
_MIN_EIGEN_WIDTH = 1e-2
#: The split point ``w'phi`` is kept this fraction of the width away from the slab's ends.
_SPLIT_MARGIN = 0.1


@dataclass(frozen=True)
class BranchBoundSettings:
    """Settings of :func:`branch_and_bound`.

    Parameters
    ----------
    gap
        Relative gap ``(f - bound) / max(1, |f|)`` at which the search stops (and nodes are pruned).
    max_nodes
        Largest number of relaxations solved (the root included).
    branching
        ``"eigen"`` or ``"coordinate"`` (see the module docstring).
    n_draws
        Lines of Algorithm 1 per node (0: only the relaxed point and its refinement).
    max_refine_iter
        Largest number of QPs of the refinement per node (0: no refinement).
    sdp_solver, sdp_fallback
        Backend of the node relaxations, and the one tried when it gives no certified bound
        (None: none).
    node_ms_estimate
        A node is started only if at least this much time is left before the deadline (the
        first node's measured cost replaces it once known).
    vertex_starts, max_switches
        Before the first node, refine from the best ``vertex_starts`` vertices of the input box
        that switch at most ``max_switches`` times (:func:`~afdmpc.solvers.multistart.multi_start`):
        a cheap search that often finds the global optimum of a loose step at once, which then
        prunes the nodes.  0: no vertex starts.
    """

    gap: float = 1e-4
    max_nodes: int = 64
    branching: str = "eigen"
    n_draws: int = 8
    max_refine_iter: int = 20
    sdp_solver: str = "fast"
    sdp_fallback: str | None = "clarabel"
    node_ms_estimate: float = 0.3
    vertex_starts: int = 4
    max_switches: int = 2

    def __post_init__(self) -> None:
        if not _non_negative_number(self.gap):
            raise SettingsError(f"must be a non-negative number, got {self.gap!r}", field="gap")
        for name in ("max_nodes", "n_draws", "max_refine_iter", "vertex_starts", "max_switches"):
            value = getattr(self, name)
            low = 1 if name == "max_nodes" else 0
            if (isinstance(value, bool) or not isinstance(value, (int, np.integer)) or isinstance(value, np.timedelta64)
                    or value < low):
                raise SettingsError(f"must be an integer >= {low}, got {value!r}", field=name)
        if not isinstance(self.branching, str) or self.branching not in BRANCHING_RULES:
            raise SettingsError(f"{self.branching!r} is not one of {', '.join(map(repr, BRANCHING_RULES))}",
                                field="branching")
        if not _non_negative_number(self.node_ms_estimate):
            raise SettingsError(f"must be a non-negative number, got {self.node_ms_estimate!r}",
                                field="node_ms_estimate")


def _non_negative_number(value: object) -> bool:
    """Whether ``value`` is a finite real number >= 0 (an int beyond a float's range is not finite)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    try:
        return math.isfinite(float(value)) and float(value) >= 0.0
    except OverflowError:
        return False


@dataclass(frozen=True, eq=False)
class BranchBoundResult:
    """Result of :func:`branch_and_bound`.

    Attributes
    ----------
    u, objective
        The best feasible point (never worse than the incumbent; None and ``inf`` if none).
    lower_bound
        Certified lower bound of the global optimum: the lowest bound of the open nodes and of
        those pruned for being within ``gap`` of the best point (the objective itself when every
        node was pruned as infeasible); None when no node was bounded.
    status
        OPTIMAL when the relative gap is at most ``settings.gap``; TIME_LIMIT when the deadline
        stopped the search; SUBOPTIMAL when ``max_nodes`` did (or no node could be split);
        INFEASIBLE when the root relaxation is infeasible (the problem is); NO_FEASIBLE_POINT
        when no point was found; FAILED when the root relaxation gave no bound.
    nodes
        Relaxations solved (the root included).
    improved
        Whether the point is better than the incumbent.
    node_ms
        Wall time of each node (relaxation plus upper bounds), in ms.
    info
        ``open_nodes``, ``pruned_nodes``, ``infeasible_nodes``, ``failed_nodes``, ``depth`` and
        the SDP status of the root.
    """

    u: np.ndarray | None
    objective: float
    lower_bound: float | None
    status: SolveStatus
    nodes: int
    improved: bool
    node_ms: tuple[float, ...] = ()
    info: dict[str, object] = field(default_factory=dict)

    @property
    def relative_gap(self) -> float | None:
        """``(objective - lower_bound) / max(1, |objective|)`` (None without a bound or a point)."""
        if self.lower_bound is None or self.u is None:
            return None
        return (self.objective - self.lower_bound) / max(1.0, abs(self.objective))


@dataclass(frozen=True, eq=False)
class _Slab:
    """``lo <= w'u <= hi``; ``key`` identifies the direction (a coordinate, or a fresh number)."""

    key: int
    w: np.ndarray
    lo: float
    hi: float


@dataclass(order=True)
class _Node:
    bound: float
    order: int
    slabs: tuple[_Slab, ...] = field(compare=False)
    solution: SDPSolution | None = field(compare=False, default=None)
    depth: int = field(compare=False, default=0)


def _relative_gap(objective: float, bound: float) -> float:
    if not math.isfinite(objective):
        return math.inf
    return (objective - bound) / max(1.0, abs(objective))


class _Search:
    """State of one branch and bound (the root problem, its bounding box, the best point)."""

    def __init__(self, problem: DiscriminationProblem, settings: BranchBoundSettings,
                 rng: np.random.Generator) -> None:
        self.problem = problem
        self.settings = settings
        self.rng = rng
        self.lines = LineData(problem)
        self.refiner = Refiner(problem, max_iter=settings.max_refine_iter, line_data=self.lines) \
            if settings.max_refine_iter else None
        self.box_lo, self.box_hi = _bounding_box(problem)
        self.u: np.ndarray | None = None
        self.objective = math.inf
        self.next_key = problem.n  # keys below n are coordinates

    # -- points ------------------------------------------------------------------------------
    def offer(self, u: np.ndarray | None) -> None:
        if u is None:
            return
        try:
            u = np.asarray(u, dtype=float)
        except (TypeError, ValueError, OverflowError):  # not a point: ignored, like an infeasible one
            return
        if u.shape != (self.problem.n,) or not np.all(np.isfinite(u)):
            return
        if violation_value(self.problem, u) > _FEASIBILITY_TOL:
            return
        value = objective_value(self.problem, u)
        if math.isfinite(value) and value < self.objective:
            self.u, self.objective = u.copy(), value

    def upper_bounds(self, U: np.ndarray, deadline: float | None) -> None:
        """Points from a node's relaxed matrix: its centre, lines of Algorithm 1, the refinement."""
        n = self.problem.n
        phi = np.array(U[:n, n], dtype=float)
        self.offer(phi)
        start = None
        best = math.inf
        if self.settings.n_draws:
            rand = randomize(self.problem, U, self.settings.n_draws, self.rng, deadline=deadline,
                             line_data=self.lines)
            if rand.u is not None:
                self.offer(rand.u)
                start, best = rand.u, rand.objective
        if start is None and violation_value(self.problem, phi) <= _FEASIBILITY_TOL:
            start, best = phi, objective_value(self.problem, phi)
        if self.refiner is not None and start is not None:
            if deadline is None or time.perf_counter() < deadline:
                res = self.refiner.run(start, deadline=deadline)
                if res.objective < best:
                    self.offer(res.u)

    def vertex_search(self, deadline: float | None) -> None:
        """Refinements from the best box vertices (:func:`~afdmpc.solvers.multistart.multi_start`)."""
        if not self.settings.vertex_starts:
            return
        from .multistart import multi_start

        refiner = self.refiner if self.refiner is not None else Refiner(self.problem, line_data=self.lines)
        res = multi_start(self.problem, self.u, self.objective, n_starts=self.settings.vertex_starts,
                          max_switches=self.settings.max_switches, refiner=refiner, deadline=deadline)
        if res.improved:
            self.offer(res.u)

    # -- nodes -------------------------------------------------------------------------------
    def restricted(self, slabs: tuple[_Slab, ...]) -> DiscriminationProblem:
        p = self.problem
        if not slabs:
            return p
        rows = np.empty((len(slabs), p.n))
        offsets = np.empty(len(slabs))
        for j, s in enumerate(slabs):
            width = s.hi - s.lo
            rows[j] = 2.0 * s.w / width
            offsets[j] = -(s.hi + s.lo) / width
        Q_c = np.vstack([np.asarray(p.Q_c), rows])
        q_c = np.concatenate([np.asarray(p.q_c), offsets])
        return DiscriminationProblem.unchecked(p.Q_J, p.q_J, p.terms, Q_c, q_c, p.separation)

    def bound(self, slabs: tuple[_Slab, ...], deadline: float | None) -> SDPSolution:
        data = relax(self.restricted(slabs))
        sol = solve_sdp(data, self.settings.sdp_solver, deadline=deadline)
        fallback = self.settings.sdp_fallback
        if (fallback is not None and fallback != self.settings.sdp_solver and sol.status is not SDPStatus.INFEASIBLE
                and sol.status is not SDPStatus.TIME_LIMIT and (sol.U is None or sol.lower_bound is None)):
            if deadline is None or time.perf_counter() < deadline:
                second = solve_sdp(data, fallback, deadline=deadline)
                if second.status is SDPStatus.INFEASIBLE or (
                        second.lower_bound is not None and second.U is not None):
                    sol = second
        return sol

    def range_of(self, w: np.ndarray, key: int, slabs: tuple[_Slab, ...]) -> tuple[float, float]:
        """Range of ``w'u`` over the bounding box, intersected with the slabs along ``key``."""
        lo = float(np.sum(np.where(w > 0, w * self.box_lo, w * self.box_hi)))
        hi = float(np.sum(np.where(w > 0, w * self.box_hi, w * self.box_lo)))
        for s in slabs:
            if s.key == key:
                lo, hi = max(lo, s.lo), min(hi, s.hi)
        return lo, hi

    def split(self, node: _Node) -> tuple[tuple[_Slab, ...], tuple[_Slab, ...]] | None:
        """The two children's slabs, or None if the node cannot be split."""
        sol = node.solution
        if sol is None or sol.U is None:
            return None
        n = self.problem.n
        U = sol.U
        phi = U[:n, n]
        W = U[:n, :n] - np.outer(phi, phi)
        W = 0.5 * (W + W.T)
        P = self._active_curvature(sol)
        bounded = np.isfinite(self.box_lo) & np.isfinite(self.box_hi)
        candidates: list[tuple[int, np.ndarray]] = []
        if self.settings.branching == "eigen" and np.all(bounded):
            vals, vecs = np.linalg.eigh(P)
            root = (vecs * np.sqrt(np.maximum(vals, 0.0))) @ vecs.T
            lam, V = np.linalg.eigh(root @ W @ root)
            for idx in range(n - 1, -1, -1):
                if lam[idx] <= 0.0:
                    break
                w = root @ V[:, idx]
                norm = float(np.max(np.abs(w)))
                if norm > 0.0:
                    w = w / norm
                    candidates.append(self._direction(w, node.slabs))
                if len(candidates) >= 2:
                    break
        diag_P = np.maximum(np.diag(P), 0.0)
        score = np.maximum(np.diag(W), 0.0) * (diag_P + 1e-3 * float(np.mean(diag_P)))
        score = np.where(bounded, score, -1.0)
        for i in np.argsort(-score):
            if score[i] <= 0.0:
                break
            w = np.zeros(n)
            w[i] = 1.0
            candidates.append((int(i), w))
            if len(candidates) >= 4:
                break
        for key, w in candidates:
            lo, hi = self.range_of(w, key, node.slabs)
            full_lo, full_hi = self.range_of(w, -1, ())
            width = hi - lo
            # a direction already cut fine is left to the coordinates (which make the search converge)
            least = _MIN_WIDTH if key < n else _MIN_EIGEN_WIDTH
            if not (math.isfinite(width) and width > least * max(full_hi - full_lo, 1e-300)):
                continue
            cut = float(np.clip(w @ phi, lo + _SPLIT_MARGIN * width, hi - _SPLIT_MARGIN * width))
            keep = tuple(s for s in node.slabs if s.key != key)
            left = keep + (_Slab(key, w, lo, cut),)
            right = keep + (_Slab(key, w, cut, hi),)
            return left, right
        return None

    def _direction(self, w: np.ndarray, slabs: tuple[_Slab, ...]) -> tuple[int, np.ndarray]:
        """The key and vector of ``w``: those of a slab of the node nearly parallel to it (so that
        the slab is narrowed, not a near copy added), or a fresh key."""
        unit = w / np.linalg.norm(w)
        for s in slabs:
            if s.key >= self.problem.n and abs(float(unit @ s.w)) / float(np.linalg.norm(s.w)) > _PARALLEL:
                return s.key, s.w
        self.next_key += 1
        return self.next_key, w

    def _active_curvature(self, sol: SDPSolution) -> np.ndarray:
        """The curvature the relaxation gives up at its solution: the negative part of
        ``Q_J - sum_k mu_k P_k`` (``mu`` the multipliers of the epigraph rows; the active term's
        ``P`` when they are missing)."""
        p = self.problem
        terms: QuadraticTerms = p.terms
        n = p.n
        U = sol.U
        assert U is not None  # split() checks it
        H = np.array(p.Q_J, dtype=float)
        if len(terms):
            mu = np.asarray(sol.mu, dtype=float)
            if mu.shape != (len(terms),) or not np.all(np.isfinite(mu)) or not mu.sum() > 0.0:
                values = np.einsum("kij,ij->k", terms.M, U[:n, :n]) + 2.0 * terms.m @ U[:n, n] + terms.z
                mu = np.zeros(len(terms))
                mu[int(np.argmin(values))] = 1.0
            H = H - np.einsum("k,kij->ij", np.maximum(mu, 0.0) / max(float(np.sum(np.maximum(mu, 0.0))), 1e-300),
                              terms.M)
        vals, vecs = np.linalg.eigh(0.5 * (H + H.T))
        P = (vecs * np.maximum(-vals, 0.0)) @ vecs.T
        if not np.any(P):
            P = np.eye(n)
        return P


def _bounding_box(problem: DiscriminationProblem) -> tuple[np.ndarray, np.ndarray]:
    from .global_ import variable_bounds

    try:
        return variable_bounds(problem)
    except Exception:  # noqa: BLE001 - an empty polytope is found infeasible by the relaxation
        n = problem.n
        return np.full(n, -np.inf), np.full(n, np.inf)


def branch_and_bound(problem: DiscriminationProblem, incumbent: np.ndarray | None = None, *,
                     deadline: float | None = None, settings: BranchBoundSettings | None = None,
                     root: SDPSolution | None = None,
                     rng: np.random.Generator | int | None = 0) -> BranchBoundResult:
    """Spatial branch and bound bounded by the relaxation (14) (see the module docstring).

    Parameters
    ----------
    problem
        The nonconvex problem (the common form of eqs. (11)-(13)).
    incumbent
        The best point known (``"refined"``'s); ignored unless feasible.  The result is never worse.
    deadline
        A ``time.perf_counter()`` value: no node starts after it and a running relaxation is
        asked to stop at it.  None: no deadline (``settings.max_nodes`` still applies).
    settings
        :class:`BranchBoundSettings` (the defaults when None).
    root
        The relaxation of ``problem`` itself, if already solved (``solve_discrimination`` has
        it): the root node is not solved again and does not count towards ``nodes``.
    rng
        Generator or seed of the draws of Algorithm 1 at the nodes.

    Returns
    -------
    BranchBoundResult
        Never raises on numerical trouble; the status says what happened.
    """
    if not isinstance(problem, DiscriminationProblem):
        raise SettingsError(f"expected a DiscriminationProblem, got {type(problem).__name__}", field="problem")
    settings = BranchBoundSettings() if settings is None else settings
    if not isinstance(settings, BranchBoundSettings):
        raise SettingsError(f"expected a BranchBoundSettings, got {type(settings).__name__}", field="settings")
    if deadline is not None:
        deadline = number_setting("deadline", deadline)  # a real number (an int beyond a float: refused)
    try:
        generator = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    except (TypeError, ValueError, OverflowError):
        raise SettingsError(f"expected a numpy Generator, a seed or None, got {rng!r}", field="rng") from None
    search = _Search(problem, settings, generator)
    search.offer(incumbent)
    start_objective = search.objective
    node_ms: list[float] = []
    info: dict[str, object] = {"pruned_nodes": 0, "infeasible_nodes": 0, "failed_nodes": 0, "depth": 0}
    heap: list[_Node] = []
    stuck: list[float] = []  # bounds of open nodes that cannot be split further

    def finish(status: SolveStatus, bound: float | None, nodes: int) -> BranchBoundResult:
        if bound is not None and search.u is not None:
            bound = min(bound, search.objective)
        improved = search.objective < start_objective
        info["open_nodes"] = len(heap) + len(stuck)
        if search.u is None and status in (SolveStatus.OPTIMAL, SolveStatus.SUBOPTIMAL):
            status = SolveStatus.NO_FEASIBLE_POINT
        return BranchBoundResult(u=search.u, objective=search.objective, lower_bound=bound, status=status,
                                 nodes=nodes, improved=improved, node_ms=tuple(node_ms), info=info)

    # -- the root -------------------------------------------------------------------------------
    nodes = 0
    t0 = time.perf_counter()
    if root is None:
        if deadline is not None and t0 >= deadline:
            return finish(SolveStatus.TIME_LIMIT, None, 0)
        root = search.bound((), deadline)
        nodes = 1
    info["root_sdp_status"] = root.status.value
    if root.status is SDPStatus.INFEASIBLE:
        return finish(SolveStatus.INFEASIBLE, None, nodes)
    if root.U is None or root.lower_bound is None or not math.isfinite(root.lower_bound):
        status = SolveStatus.TIME_LIMIT if root.status is SDPStatus.TIME_LIMIT else SolveStatus.FAILED
        return finish(status, None, nodes)
    if nodes:
        search.upper_bounds(root.U, deadline)
        node_ms.append(1e3 * (time.perf_counter() - t0))
    if deadline is None or time.perf_counter() < deadline:
        search.vertex_search(deadline)
    estimate_ms = node_ms[0] if node_ms else settings.node_ms_estimate
    counter = 0
    heap.append(_Node(root.lower_bound, counter, (), root, 0))

    # the lowest bound of the nodes pruned because they were within ``gap`` of the best point: part
    # of the certified bound (pruned, they still hold a part of the feasible set)
    pruned = [math.inf]

    def lowest() -> float:
        candidates = ([heap[0].bound] if heap else []) + stuck + [pruned[0]]
        low = min(candidates)
        return low if math.isfinite(low) else search.objective

    while heap:
        if _relative_gap(search.objective, lowest()) <= settings.gap:
            return finish(SolveStatus.OPTIMAL, lowest(), nodes)
        if nodes >= settings.max_nodes:
            return finish(SolveStatus.SUBOPTIMAL, lowest(), nodes)
        if deadline is not None and time.perf_counter() + 1e-3 * estimate_ms > deadline:
            return finish(SolveStatus.TIME_LIMIT, lowest(), nodes)
        node = heapq.heappop(heap)
        children = search.split(node)
        if children is None:
            # no spread left to cut (or only unbounded directions): its bound stays open
            stuck.append(node.bound)
            continue
        for slabs in children:
            if deadline is not None and time.perf_counter() >= deadline:
                # the unexplored child keeps the parent's bound and matrix (to split it later)
                counter += 1
                heapq.heappush(heap, _Node(node.bound, counter, slabs, node.solution, node.depth + 1))
                continue
            t_node = time.perf_counter()
            sol = search.bound(slabs, deadline)
            nodes += 1
            node_ms.append(1e3 * (time.perf_counter() - t_node))
            if sol.status is SDPStatus.INFEASIBLE:
                info["infeasible_nodes"] = int(info["infeasible_nodes"]) + 1  # type: ignore[call-overload]
                continue
            if sol.U is None or sol.lower_bound is None or not math.isfinite(sol.lower_bound):
                # no certified bound: the parent's stands, and the node cannot be split
                info["failed_nodes"] = int(info["failed_nodes"]) + 1  # type: ignore[call-overload]
                stuck.append(node.bound)
                continue
            search.upper_bounds(sol.U, deadline)
            node_ms[-1] = 1e3 * (time.perf_counter() - t_node)
            bound = max(sol.lower_bound, node.bound)
            info["depth"] = max(int(info["depth"]), node.depth + 1)  # type: ignore[call-overload]
            if _relative_gap(search.objective, bound) <= settings.gap:
                info["pruned_nodes"] = int(info["pruned_nodes"]) + 1  # type: ignore[call-overload]
                pruned[0] = min(pruned[0], bound)
                continue
            counter += 1
            heapq.heappush(heap, _Node(bound, counter, slabs, sol, node.depth + 1))
        estimate_ms = max(estimate_ms, float(np.median(node_ms))) if node_ms else estimate_ms
        # drop the open nodes the best point now dominates
        dominated = [nd.bound for nd in heap if _relative_gap(search.objective, nd.bound) <= settings.gap]
        if dominated:
            pruned[0] = min([pruned[0], *dominated])
            heap = [nd for nd in heap if _relative_gap(search.objective, nd.bound) > settings.gap]
            heapq.heapify(heap)
    if stuck and _relative_gap(search.objective, lowest()) > settings.gap:
        return finish(SolveStatus.SUBOPTIMAL, lowest(), nodes)
    return finish(SolveStatus.OPTIMAL, lowest() if search.u is not None else None, nodes)


def warm_up(sdp_solver: str = "fast") -> None:
    """Run a small search once so that every compiled path of a node (restricted relaxations,
    their certificates, the draws and the refinement) is compiled or loaded before a control loop."""
    rng = np.random.default_rng(0)
    B = rng.standard_normal((3, 3))
    problem = DiscriminationProblem(
        Q_J=np.eye(3), q_J=np.array([0.3, -0.2, 0.1]),
        terms=[(B.T @ B, np.array([0.2, 0.0, -0.1]), 0.0), (2.0 * np.eye(3), np.zeros(3), 0.5)],
        Q_c=np.eye(3), q_c=np.zeros(3))
    branch_and_bound(problem, None, settings=BranchBoundSettings(max_nodes=7, gap=0.0, sdp_solver=sdp_solver))
    from .multistart import warm_up as warm_up_vertices

    warm_up_vertices()  # the vertex starts, with the argument types of a control step
