"""The compiled evaluation of the vicinity search against its numpy reference, and its warm-up.

:mod:`afdmpc.identification_kernels` lifts a family point, fits the window and forms the Jacobian
of the residual in one compiled call; the numpy path of :mod:`afdmpc.identification`
(:func:`_point_window_data`, :func:`_fit_point`, :func:`_residual_jacobian`) is the reference.
They agree to round-off (the sums run in another order, the SVD is another algorithm).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from numba.core.registry import CPUDispatcher

import afdmpc
import afdmpc.identification as identification
import afdmpc.identification_kernels as kernels
from afdmpc.identification import IdentificationSettings, Identifier
from afdmpc.models import Mode, ModelBank, pitch_actuator, pitch_actuator_family

TS = 0.01


def _reference(point, L, u, y, rho_x):
    data, derivatives = identification._point_window_data(point, L)
    fit, factors, solution = identification._fit_point(data, u, y, None, rho_x)
    J = identification._residual_jacobian(factors, solution, derivatives[0], derivatives[1], u, None)
    return fit, solution, J


def _compare(point, L, u, y, rho_x, outcome):
    fit, solution, J_ref = _reference(point, L, u, y, rho_x)
    status, vm, x0, r, J, multiplier, active, jacobian_ok = outcome
    assert status == kernels.OK
    e = y / point.D_d - identification._point_window_data(point, L)[0].HiG @ u
    scale = np.linalg.norm(e) + 1e-300
    assert abs(vm - fit.vm) <= 1e-11 * scale
    np.testing.assert_allclose(r, fit.residual_vector, rtol=0, atol=1e-11 * scale)
    np.testing.assert_allclose(x0, fit.x0, rtol=1e-9, atol=1e-12 * max(1.0, np.abs(fit.x0).max()))
    assert active == solution.active
    if np.isfinite(solution.multiplier):
        assert multiplier == pytest.approx(solution.multiplier, rel=1e-8, abs=1e-12 * scale**2)
    assert jacobian_ok == (J_ref is not None)
    if J_ref is not None:
        np.testing.assert_allclose(J, J_ref, rtol=0, atol=1e-9 * (np.abs(J_ref).max() + 1e-3 * scale))


@pytest.mark.parametrize("seed", range(4))
def test_compiled_evaluation_matches_the_numpy_reference_on_random_points(seed):
    rng = np.random.default_rng(seed)
    family = pitch_actuator_family(TS)
    for _ in range(150):
        L = int(rng.integers(1, 13))
        theta = np.array([rng.uniform(0.05, 2.0), rng.uniform(2.0, 120.0)])
        u = rng.standard_normal(L)
        y = rng.standard_normal(L) * rng.choice([1e-3, 1.0, 10.0])
        rho_x = float(rng.choice([np.inf, 10.0, 1.0, 0.1, 1e-3, 0.0]))
        point = family.builder.point(theta, True)
        uy = np.concatenate((u, y))
        pitch = kernels.pitch_fit(theta[0], theta[1], TS, uy, L, rho_x)
        _compare(point, L, u, y, rho_x, pitch)
        # the generic kernel on the packed point: the same point, bit for bit the same answer
        generic = kernels.point_fit(kernels.pack_point(point), 2, 2, 1.0, uy, L, rho_x)
        for a, b in zip(pitch, generic, strict=True):
            np.testing.assert_array_equal(a, b)
        # and with another D_d (H_L = D_d I)
        scaled = dataclasses.replace(point, D_d=0.5)
        _compare(scaled, L, u, y, rho_x, kernels.point_fit(kernels.pack_point(scaled), 2, 2, 0.5, uy, L, rho_x))


def test_compiled_evaluation_declines_outside_the_closed_form():
    """Outside the closed form's range or the family's domain the kernel fails and the search
    takes the numpy path (which uses the ``expm`` or reports the failure)."""
    uy = np.arange(8.0)
    for zeta, omega in [(0.5, -1.0), (0.5, 0.0), (np.nan, 3.0), (30.0, 1e4)]:
        assert kernels.pitch_fit(zeta, omega, TS, uy, 4, 1.0)[0] == kernels.FAILED


def _searches(identifier_kwargs, seeds):
    """The vicinity search's answers with the compiled evaluation and with the numpy reference."""
    family = pitch_actuator_family(TS)
    out = []
    for seed in seeds:
        rng = np.random.default_rng(seed)
        centre = np.array([rng.uniform(0.3, 0.9), rng.uniform(5.0, 12.0)])
        radius = rng.uniform(0.3, 1.5)
        plant = pitch_actuator(*(centre + rng.standard_normal(2) * radius), TS)
        L = 10
        u = np.clip(np.cumsum(rng.standard_normal(L)) * 0.4, -2.0, 2.0)
        y = plant.simulate(u, rng.uniform(-0.2, 0.2, 2))[0] + rng.choice([0.0, 1e-2]) * rng.standard_normal(L)
        answers = []
        for compiled in (True, False):
            bank = ModelBank((Mode.vicinity("v", family, tuple(centre), radius),))
            identifier = Identifier(bank, IdentificationSettings(L, **identifier_kwargs))
            cache = identification._vicinity_cache(identifier, bank.modes[0], family)
            assert cache.compiled == "pitch"
            if not compiled:
                cache.compiled = None
            fit = identifier.fit(u, y, 0)
            answers.append((np.asarray(fit.thetas[0]), float(fit.vm[0]), np.linalg.norm(y)))
        out.append(answers)
    return out


@pytest.mark.parametrize("rho_x", [50.0, 0.2])
def test_search_with_the_compiled_evaluation_agrees_with_the_reference(rho_x):
    for (theta, vm, norm_y), (theta_ref, vm_ref, _) in _searches({"rho_x": rho_x}, range(12)):
        np.testing.assert_allclose(theta, theta_ref, rtol=1e-9)
        assert abs(vm - vm_ref) <= 1e-9 * vm_ref + 1e-13 * (1.0 + norm_y)


def _signatures() -> dict[str, set[str]]:
    return {name: set(map(str, f.signatures)) for name, f in vars(kernels).items() if isinstance(f, CPUDispatcher)}


def test_no_identification_kernel_is_compiled_inside_a_vicinity_run():
    """The Identifier of a bank with a vicinity compiles (or loads) its kernels at construction."""
    scenario = afdmpc.load_scenario("pitch-fault-vicinity").with_(steps=40)
    Identifier(scenario.bank, IdentificationSettings(scenario.controller.window, 50.0))
    before = _signatures()
    assert before["point_fit"] and before["pitch_fit"]
    afdmpc.simulate(scenario, scenario.controller.replace(kind="discriminating"), noise_sigma=0.01)
    afdmpc.simulate(scenario, scenario.controller.replace(kind="discriminating"), missing=(5, 6, 20))
    after = _signatures()
    new = {key: sigs - before.get(key, set()) for key, sigs in after.items() if sigs - before.get(key, set())}
    assert not new, f"compiled inside the loop: {new}"


class _OtherBuilder:
    """A family with a fast path that is not the pitch actuator's builder (the generic compiled evaluation)."""

    def __call__(self, theta):
        from afdmpc.models import _pitch_from_theta

        return _pitch_from_theta(theta, TS, "other")

    def point(self, theta, derivatives=False):
        from afdmpc.models import _pitch_point

        return _pitch_point(theta[0], theta[1], TS, derivatives)


def test_generic_compiled_evaluation_in_a_search_agrees_with_the_reference():
    from afdmpc.models import ModelFamily

    family = ModelFamily(_OtherBuilder(), ("zeta", "omega"))
    for seed in range(6):
        rng = np.random.default_rng(seed)
        centre = np.array([rng.uniform(0.3, 0.9), rng.uniform(5.0, 12.0)])
        radius = rng.uniform(0.3, 1.5)
        plant = pitch_actuator(*(centre + rng.standard_normal(2) * radius), TS)
        u = np.clip(np.cumsum(rng.standard_normal(10)) * 0.4, -2.0, 2.0)
        y = plant.simulate(u, rng.uniform(-0.2, 0.2, 2))[0] + 1e-2 * rng.standard_normal(10)
        answers = []
        for compiled in (True, False):
            bank = ModelBank((Mode.vicinity("v", family, tuple(centre), radius),))
            identifier = Identifier(bank, IdentificationSettings(10, 50.0))
            cache = identification._vicinity_cache(identifier, bank.modes[0], family)
            assert cache.compiled == "point"
            if not compiled:
                cache.compiled = None
            fit = identifier.fit(u, y, 0)
            answers.append((np.asarray(fit.thetas[0]), float(fit.vm[0])))
        np.testing.assert_allclose(answers[0][0], answers[1][0], rtol=1e-9)
        assert answers[0][1] == pytest.approx(answers[1][1], rel=1e-9, abs=1e-12)
