"""Ground truth: the exact pendulum solution against an independent integration, and noise."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from accel_rt import sim


def integrate(theta0, v0, omega, xi, t):
    def rhs(_, y):
        return [y[1], -2 * xi * omega * y[1] - omega**2 * np.sin(y[0])]

    return solve_ivp(
        rhs, (0, t[-1]), [theta0, v0], method="Radau", t_eval=t, rtol=1e-12, atol=1e-15
    ).y[0]


@pytest.mark.parametrize("amplitude", [np.deg2rad(0.5), np.deg2rad(2.0), 0.5])
def test_exact_undamped_solution_matches_an_independent_integrator(amplitude):
    omega = 2 * np.pi * 5
    t = np.linspace(0, 2.0, 2001)
    exact = sim.swing(t, amplitude, np.pi / 2, omega)  # phase π/2: released from rest at t=0
    assert exact[0] == pytest.approx(amplitude, rel=1e-13)
    ref = integrate(amplitude, 0.0, omega, 0.0, t)
    assert np.max(np.abs(exact - ref)) < 1e-9 * max(1.0, amplitude / 0.03)


def test_nonlinear_frequency_is_the_elliptic_period_and_close_to_lindstedt():
    omega = 2 * np.pi * 5
    A = np.deg2rad(2.0)
    w = sim.nonlinear_frequency(A, omega)
    # Period check: the swing repeats after 2π/w.
    t = np.array([0.3, 0.3 + 2 * np.pi / w])
    x = sim.swing(t, A, 0.4, omega)
    assert x[1] == pytest.approx(x[0], abs=1e-13)
    # First order (eq. 11): ω0 = ω(1 − A²/16); the next term is O(A⁴).
    assert w / omega == pytest.approx(1 - A**2 / 16, abs=A**4 / 100)


def test_phase_convention_matches_a_small_sine():
    omega = 2 * np.pi * 2
    A = 1e-4  # essentially linear
    t = np.linspace(0, 1, 500)
    np.testing.assert_allclose(sim.swing(t, A, 0.7, omega), A * np.sin(omega * t + 0.7), atol=1e-12)


def test_damped_swing_continues_the_undamped_state_and_decays():
    omega, xi, A = 2 * np.pi * 5, 1e-2, np.deg2rad(2)
    t = np.linspace(0, 3.0, 3001)
    x = sim.swing(t, A, 1.1, omega, xi)
    assert x[0] == pytest.approx(sim.swing(np.array([0.0]), A, 1.1, omega)[0], abs=1e-15)
    # The envelope decays as e^(−ξωt) to first order.
    late = np.max(np.abs(x[-200:]))
    assert late == pytest.approx(A * np.exp(-xi * omega * 2.9), rel=0.05)


def test_ar1_noise_has_the_stated_autocovariance():
    rng = np.random.default_rng(0)
    n, sigma, rho = 400_000, 2.0, 0.9
    e = sim.ar1_noise(n, sigma, rho, rng)
    # std error of a variance estimate of correlated data: ~√(2(1+ρ²)/(n(1−ρ²)))
    assert e.var() == pytest.approx(sigma**2, rel=0.03)
    r1 = np.mean(e[1:] * e[:-1]) / e.var()
    assert r1 == pytest.approx(rho, abs=0.005)


def test_simulate_assembles_the_measurement_and_its_truth():
    rec = sim.simulate(
        1000,
        1e-3,
        2 * np.pi * 5,
        amplitude=0.01,
        phase=0.2,
        acceleration=sim.acceleration_profile(
            np.arange(1, 1001) * 1e-3, "steps", 0.5, steps=((0.5, 0.1),)
        ),
        k_alpha=10.0,
        sigma_white=1e-6,
        lsb=1e-9,
        seed=4,
    )
    assert rec.alpha_h[0] == pytest.approx(0.05)
    assert rec.alpha_h[-1] == pytest.approx(0.06)
    np.testing.assert_allclose(rec.angle, rec.alpha_h + rec.alpha_v + rec.noise, atol=5.1e-10)
    assert np.all(np.abs(rec.angle / 1e-9 - np.round(rec.angle / 1e-9)) < 1e-6)
    again = sim.simulate(
        1000, 1e-3, 2 * np.pi * 5, amplitude=0.01, phase=0.2, sigma_white=1e-6, seed=4
    )
    same = sim.simulate(
        1000, 1e-3, 2 * np.pi * 5, amplitude=0.01, phase=0.2, sigma_white=1e-6, seed=4
    )
    np.testing.assert_array_equal(again.angle, same.angle)
