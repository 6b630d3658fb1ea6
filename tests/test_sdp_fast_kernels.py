"""Property tests: the compiled kernels of sdp_fast against their numpy reference in sdp.py."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from afdmpc.solvers import sdp_fast
from afdmpc.solvers.problem import DiscriminationProblem
from afdmpc.solvers.sdp import SDPSolution, certify_dual, dual_slack, numerical_rank, relax, relaxation_residual
from afdmpc.solvers.sdp_fast import linalg, operators
from afdmpc.solvers.sdp_fast.certificate import _checked_solution, _row_values
from afdmpc.solvers.sdp_fast.clock import COMPILED_CLOCK, now

PROPERTY = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def instance(seed: int, n: int, K: int, L: int, extra_rows: int, tighten: bool):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    terms = []
    for _ in range(K):
        B = rng.normal(size=(n, n))
        terms.append((B @ B.T / n, 0.5 * rng.normal(size=n), rng.normal()))
    Q_c = np.vstack([np.eye(n) / rng.uniform(1.0, 3.0), 0.3 * rng.normal(size=(extra_rows, n))])
    q_c = np.concatenate([np.zeros(n), 0.1 * rng.normal(size=extra_rows)])
    separation = []
    for _ in range(L):
        W = rng.normal(size=(n, n))
        separation.append((0.5 * W @ W.T / n, 0.1 * rng.normal(size=n), 0.0))
    problem = DiscriminationProblem(A @ A.T / n, rng.normal(size=n), terms, Q_c, q_c, separation)
    return rng, relax(problem, tighten=tighten)


sizes = dict(seed=st.integers(0, 100_000), n=st.integers(1, 7), K=st.integers(0, 5), L=st.integers(0, 3),
             extra_rows=st.integers(0, 2), tighten=st.booleans())


@PROPERTY
@given(**sizes, scale=st.floats(1e-6, 10.0))
def test_certificate_agrees_with_certify_dual(seed, n, K, L, extra_rows, tighten, scale):
    """Random multipliers (most not dual feasible): the same decision, bound and repaired point."""
    rng, data = instance(seed, n, K, L, extra_rows, tighten)
    lam = scale * rng.normal()
    mu = rng.uniform(-0.2, 1.0, size=data.K)
    nu = scale * rng.uniform(-0.5, 2.0, size=data.J)
    eta = scale * rng.uniform(-0.5, 1.0, size=data.L)
    zeta = scale * rng.uniform(-0.5, 1.0, size=data.R)
    reference = certify_dual(data, lam, mu, nu, eta, zeta)
    compiled = sdp_fast._certificate(data, sdp_fast.layout(data), lam, mu, nu, eta, zeta)
    np.testing.assert_allclose(compiled.mu, reference.mu, rtol=1e-14, atol=1e-15)
    if (reference.lower_bound is None) != (compiled.lower_bound is None):
        # the two eigenvalue routines may decide differently only at the margin itself
        Z = dual_slack(data, reference.lam, reference.mu, reference.nu, reference.eta, reference.zeta)
        z_min = np.linalg.eigvalsh(Z)[0]
        margin = 16.0 * data.size * np.finfo(float).eps * (1.0 + np.linalg.norm(Z))
        assert abs(z_min - margin) < 1e3 * margin
        return
    if compiled.lower_bound is None:
        return
    Z = dual_slack(data, compiled.lam, compiled.mu, compiled.nu, compiled.eta, compiled.zeta)
    assert np.linalg.eigvalsh(Z)[0] >= 0.0
    assert compiled.lower_bound == pytest.approx(reference.lower_bound, rel=1e-9, abs=1e-9 * (1 + scale))


@PROPERTY
@given(**sizes, rank=st.integers(1, 8), perturb=st.sampled_from([0.0, 1e-6, 1e-3]))
def test_primal_check_agrees_with_relaxation_residual(seed, n, K, L, extra_rows, tighten, rank, perturb):
    rng, data = instance(seed, n, K, L, extra_rows, tighten)
    lay = sdp_fast.layout(data)
    m = data.size
    W = rng.normal(size=(m, min(rank, m)))
    U = W @ W.T / m - perturb * np.eye(m)
    U[-1, -1] += rng.normal(scale=1e-3)
    t_values, s_values = np.empty(data.K), np.empty(data.L)
    trCU, residual, rank_c = sdp_fast._primal_check(lay.C, lay.T, lay.S, lay.S_rhs, lay.h, lay.rlt_left,
                                                    lay.rlt_right, U.copy(), 1e-6, t_values, s_values)
    assert residual == pytest.approx(relaxation_residual(data, U), rel=1e-9, abs=1e-12)
    eig = np.linalg.eigvalsh(U)
    # the rank is a threshold count: equal unless an eigenvalue sits at the threshold itself
    gaps = np.abs(eig - 1e-6 * eig[-1])
    if gaps.min() > 1e-9 * abs(eig).max():
        assert rank_c == numerical_rank(U)
    assert trCU == pytest.approx(float(np.sum(data.C * U)), rel=1e-12, abs=1e-12)
    np.testing.assert_allclose(t_values, np.einsum("kij,ij->k", data.T, U), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(s_values, np.einsum("lij,ij->l", data.S, U), rtol=1e-12, atol=1e-12)
    t2, s2 = np.empty(data.K), np.empty(data.L)
    _row_values(lay.T, lay.S, U, t2, s2)
    np.testing.assert_allclose(t2, t_values, rtol=1e-14, atol=1e-14)


@PROPERTY
@given(**sizes, scale=st.floats(1e-6, 10.0), rank=st.integers(1, 8))
def test_checks_of_a_solve_in_one_call_are_the_separate_checks(seed, n, K, L, extra_rows, tighten, scale, rank):
    """The fused checks of a solve (certificate, primal check, smallest term) give bit for bit
    what the separate kernels give, the trace-direction repair included."""
    rng, data = instance(seed, n, K, L, extra_rows, tighten)
    lay = sdp_fast.layout(data)
    m = data.size
    W = rng.normal(size=(m, min(rank, m)))
    U = W @ W.T / m
    lam = scale * rng.normal()
    mu = rng.uniform(-0.2, 1.0, size=data.K)
    nu = scale * rng.uniform(-0.5, 2.0, size=data.J)
    eta = scale * rng.uniform(-0.5, 1.0, size=data.L)
    zeta = scale * rng.uniform(-0.5, 1.0, size=data.R)
    fused_U = U.copy()
    cert, trCU, residual, rank_f, smallest = _checked_solution(data, lay, fused_U, 1e-6, lam, mu, nu, eta, zeta)
    reference = sdp_fast._certificate(data, lay, lam, mu, nu, eta, zeta)
    t_values, s_values = np.empty(data.K), np.empty(data.L)
    separate_U = U.copy()
    checks = sdp_fast._primal_check(lay.C, lay.T, lay.S, lay.S_rhs, lay.h, lay.rlt_left, lay.rlt_right,
                                    separate_U, 1e-6, t_values, s_values)
    assert (trCU, residual, rank_f) == checks
    assert smallest == (float(np.min(t_values)) if data.K else 0.0)
    assert np.array_equal(fused_U, separate_U)  # symmetrised in place by both
    assert (cert.lower_bound, cert.lam, cert.correction) == (reference.lower_bound, reference.lam,
                                                            reference.correction)
    for name in ("mu", "nu", "eta", "zeta"):
        assert np.array_equal(getattr(cert, name), getattr(reference, name))


def test_a_solution_assembled_in_place_has_every_field():
    """The fast solver's solution, written field by field into the instance, is a complete
    SDPSolution: every field of the dataclass is set, and it compares as one built by __init__."""
    _rng, data = instance(3, 4, 3, 1, 1, False)
    sol = sdp_fast.solve(data)
    names = [f.name for f in dataclasses.fields(SDPSolution)]
    assert sorted(vars(sol)) == sorted(names)
    rebuilt = SDPSolution(**{name: getattr(sol, name) for name in names})
    assert all(getattr(rebuilt, name) is getattr(sol, name) for name in names)
    assert sol.infeasibility is None and sol.lower_bound is not None
    with pytest.raises(dataclasses.FrozenInstanceError):
        sol.s = 0.0  # type: ignore[misc]


@PROPERTY
@given(seed=st.integers(0, 100_000), m=st.integers(1, 12), spread=st.floats(0.0, 8.0))
def test_eigenvalue_kernels_agree_with_lapack(seed, m, spread):
    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.normal(size=(m, m)))
    eig = np.sort(rng.normal(size=m) * 10.0 ** rng.uniform(-spread, 0.0, size=m))
    A = (Q * eig) @ Q.T
    A = 0.5 * (A + A.T)
    d, e = np.empty(m), np.zeros(max(m - 1, 1))
    linalg._tridiagonalise(A.copy(), d, e, np.empty(m), np.empty(m))
    lo, hi = linalg._padded_gershgorin(d, e)
    smallest = linalg._smallest_eigenvalue(d, e, lo, hi)
    reference = np.linalg.eigvalsh(A)
    scale = np.abs(reference).max() + 1e-300
    assert smallest == pytest.approx(reference[0], abs=64 * m * np.finfo(float).eps * scale)
    for x in np.linspace(reference[0] - 1.0, reference[-1] + 1.0, 7):
        if np.min(np.abs(reference - x)) > 1e-10 * scale:
            assert linalg._count_below(d, e, x) == int(np.sum(reference < x))


@PROPERTY
@given(seed=st.integers(0, 100_000), m=st.integers(1, 12), indefinite=st.booleans())
def test_cholesky_kernels_agree_with_numpy(seed, m, indefinite):
    rng = np.random.default_rng(seed)
    W = rng.normal(size=(m, m))
    A = W @ W.T + (-5.0 if indefinite else 1e-3) * np.eye(m)
    out = np.zeros((m, m))
    ok = linalg._cholesky(A, out)
    definite = bool(np.linalg.eigvalsh(A)[0] > 0.0)
    assert ok == definite
    if not ok:
        return
    np.testing.assert_allclose(out, np.linalg.cholesky(A), rtol=1e-9, atol=1e-9 * np.abs(A).max())
    b = rng.normal(size=m)
    x = np.empty(m)
    linalg._chol_solve(out, np.ascontiguousarray(out.T), b, x)
    np.testing.assert_allclose(A @ x, b, rtol=1e-6, atol=1e-6 * np.abs(b).max())
    inv = np.zeros((m, m))
    linalg._lower_inverse(out, inv)
    np.testing.assert_allclose(inv @ out, np.eye(m), atol=1e-8 * np.linalg.cond(out))


@PROPERTY
@given(**sizes)
def test_linear_maps_agree_with_their_definition(seed, n, K, L, extra_rows, tighten):
    """``A(X)`` and ``A*(y)`` of the compiled operators against the matrices of sdp.py."""
    rng, data = instance(seed, n, K, L, extra_rows, tighten)
    lay = sdp_fast.layout(data)
    F, _rhs, _f = lay.full_rows()
    m, nf, nv = lay.m, F.shape[0], lay.V.shape[0]
    nl = lay.term_ptr.shape[0] - 1
    X = rng.normal(size=(m, m))
    X = 0.5 * (X + X.T)
    e = np.zeros(m)
    e[-1] = 1.0
    low = [np.outer(e, e)] + [-np.outer(h, h) for h in data.h] + list(data.G)  # the bounds: -h h' >= -1
    mats = list(F) + low
    diag_only = data.R == 0
    out = np.empty(nf + nl)
    operators._apply_A(X, F.reshape(nf, m * m), lay.V, lay.term_ptr, lay.term_a, lay.term_b, lay.term_c,
                       diag_only, np.empty((nv, m)), np.empty((nv, nv)), out)
    np.testing.assert_allclose(out, [np.sum(A * X) for A in mats], rtol=1e-12, atol=1e-12)
    y = rng.normal(size=nf + nl)
    At = np.empty((m, m))
    operators._apply_At(y, F.reshape(nf, m * m), lay.V, lay.term_ptr, lay.term_a, lay.term_b, lay.term_c,
                        diag_only, np.empty((nv, nv)), np.empty((nv, m)), np.empty((m, m)), At)
    np.testing.assert_allclose(At, sum(c * A for c, A in zip(y, mats, strict=True)), rtol=1e-12, atol=1e-12)


@pytest.mark.skipif(not COMPILED_CLOCK, reason="no compiled clock on this platform")
def test_compiled_clock_is_on_the_time_base_of_perf_counter():
    now()  # compile
    before = time.perf_counter()
    value = now()
    after = time.perf_counter()
    assert before <= value <= after
