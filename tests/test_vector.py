"""The vector of N single-axis sensors, its covariance, parity and fault isolation, against
independent references: a dense GLS by np.linalg.lstsq, a Monte Carlo of the estimator,
the noncentral χ² of the detection test, brute-force leave-one-out fits."""

import doctest
import math

import numpy as np
import pytest
from scipy.stats import chi2, ncx2

from accel_rt.estimation import vector
from accel_rt.estimation.vector import (
    GeometryError,
    VectorCombiner,
    check_geometry,
    combine,
    isolability,
    parity_matrix,
)

TETRAHEDRON = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]]) / math.sqrt(3)
_G = (1 + 5**0.5) / 2
#: six axes normal to the faces of a dodecahedron: the classic redundant-IMU geometry
DODECAHEDRON = np.array(
    [[0, 1, _G], [0, -1, _G], [1, _G, 0], [-1, _G, 0], [_G, 0, 1], [_G, 0, -1]]
) / math.sqrt(1 + _G * _G)


#: an orthogonal triad's half angle about its diagonal (54.7°)
TRIAD_HALF_ANGLE = math.acos(1 / math.sqrt(3))


def cone(n, half_angle=TRIAD_HALF_ANGLE):
    """n axes evenly around a cone of the half angle (rad)."""
    t = half_angle
    ph = 2 * np.pi * np.arange(n) / n
    return np.c_[np.sin(t) * np.cos(ph), np.sin(t) * np.sin(ph), np.full(n, np.cos(t))]


def random_axes(rng, n):
    h = rng.normal(size=(n, 3))
    return h / np.linalg.norm(h, axis=1, keepdims=True)


def dense_gls(H, a, s):
    """â and (HᵀWH)⁻¹ of one epoch by lstsq on the whitened system, and its χ²."""
    Hw, aw = H / s[:, None], a / s
    x, res, _, _ = np.linalg.lstsq(Hw, aw, rcond=None)
    cov = np.linalg.inv(Hw.T @ Hw)
    return x, cov, float(np.sum((aw - Hw @ x) ** 2))


@pytest.mark.parametrize("n", [3, 4, 5, 7])
def test_vector_and_covariance_equal_a_dense_gls(n):
    rng = np.random.default_rng(100 + n)
    H = random_axes(rng, n)
    T = 200
    truth = rng.normal(scale=5.0, size=(T, 3))
    sigma = rng.uniform(1e-6, 1e-4, size=(T, n))
    accel = truth @ H.T + rng.normal(size=(T, n)) * sigma
    r = combine(H, accel, sigma)
    for t in range(T):
        x, cov, q = dense_gls(H, accel[t], sigma[t])
        np.testing.assert_allclose(r.vector[t], x, rtol=0, atol=1e-10 * np.abs(x).max())
        np.testing.assert_allclose(r.covariance[t], cov, rtol=1e-9, atol=1e-9 * np.abs(cov).max())
        if n > 3:
            assert r.chi2[t] == pytest.approx(q, rel=1e-6)
    assert (r.dof == n - 3).all() and r.observable.all() and r.used.all()
    if n == 3:
        assert np.isnan(r.chi2).all() and not r.fault.any() and r.parity.shape == (T, 0)


def test_covariance_matches_a_monte_carlo_of_the_estimator():
    rng = np.random.default_rng(7)
    H = random_axes(rng, 5)
    sigma = np.array([1.0, 2.0, 0.5, 1.5, 3.0]) * 1e-5
    M = 40_000
    truth = np.array([0.1, -0.2, 9.81])
    accel = truth @ H.T + rng.normal(size=(M, 5)) * sigma
    r = combine(H, accel, np.broadcast_to(sigma, accel.shape))
    C = r.covariance[0]
    err = r.vector - truth
    emp = err.T @ err / M
    # the standard error of an empirical covariance element: √((C_ii·C_jj + C_ij²)/M)
    se = np.sqrt((np.outer(np.diag(C), np.diag(C)) + C * C) / M)
    assert (np.abs(emp - C) < 5 * se).all(), (emp, C)
    assert np.abs(err.mean(axis=0)).max() < 5 * np.sqrt(np.diag(C).max() / M)  # unbiased


def test_parity_matrix_and_chi2_are_the_normalized_parity():
    rng = np.random.default_rng(3)
    H = random_axes(rng, 6)
    V = parity_matrix(H)
    assert V.shape == (3, 6)
    np.testing.assert_allclose(V @ H, 0, atol=1e-12)
    np.testing.assert_allclose(V @ V.T, np.eye(3), atol=1e-12)
    sigma = rng.uniform(0.5, 2.0, size=(50, 6))
    accel = rng.normal(size=(50, 3)) @ H.T + rng.normal(size=(50, 6)) * sigma
    r = combine(H, accel, sigma)
    for t in range(50):
        p = V @ accel[t]
        np.testing.assert_allclose(r.parity[t], p, rtol=1e-12, atol=1e-12)
        assert r.parity_norm[t] == pytest.approx(np.linalg.norm(p), rel=1e-9)
        q = p @ np.linalg.solve(V @ np.diag(sigma[t] ** 2) @ V.T, p)
        assert r.chi2[t] == pytest.approx(q, rel=1e-9)


@pytest.mark.parametrize("p", [1e-2, 1e-3])
@pytest.mark.parametrize("axes", [TETRAHEDRON, DODECAHEDRON], ids=["tetrahedron", "dodecahedron"])
def test_false_alarm_rate_on_clean_data_is_parity_p(p, axes):
    rng = np.random.default_rng(11)
    n, T = axes.shape[0], 200_000
    sigma = rng.uniform(0.5, 2.0, size=(T, n))
    accel = np.array([1.0, 2.0, 9.8]) @ axes.T + rng.normal(size=(T, n)) * sigma
    r = VectorCombiner(axes, parity_p=p)(accel, sigma)
    assert r.threshold[0] == pytest.approx(chi2.isf(p, n - 3))
    k = int(r.fault.sum())
    assert abs(k - p * T) < 5 * math.sqrt(p * T), (k, p * T)  # binomial, 5 sd
    assert (r.isolated[~r.fault] == -1).all()


def test_four_sensors_detect_a_fault_at_the_noncentral_chi2_rate_but_never_isolate_it():
    """With N = 4 the parity is one number: a bias on any sensor explains it (every
    leave-one-out triad fits exactly), so the fault is flagged, never attributed."""
    rng = np.random.default_rng(5)
    T, bias, j = 50_000, 12.0, 2
    accel = np.array([0.0, 0.0, 9.81]) @ TETRAHEDRON.T + rng.normal(size=(T, 4))
    accel[:, j] += bias
    c = VectorCombiner(TETRAHEDRON, parity_p=1e-4)
    r = c(accel, np.ones_like(accel))
    lev = TETRAHEDRON[j] @ np.linalg.inv(TETRAHEDRON.T @ TETRAHEDRON) @ TETRAHEDRON[j]
    expected = ncx2.sf(c.thresholds[1], 1, bias**2 * (1 - lev))  # 0.98
    assert abs(r.fault.mean() - expected) < 5 * math.sqrt(expected * (1 - expected) / T)
    assert (r.isolated == -1).all()
    np.testing.assert_allclose(r.statistic, r.statistic[:, :1].repeat(4, axis=1), rtol=1e-9)
    assert not isolability(TETRAHEDRON).any()


@pytest.mark.parametrize(
    "axes,bias,rate",
    [(cone(5), 15.0, 0.99), (DODECAHEDRON, 12.0, 0.995), (cone(6), 12.0, 0.995)],
    ids=["cone5-15σ", "dodecahedron-12σ", "cone6-12σ"],
)
def test_a_biased_sensor_is_isolated(axes, bias, rate):
    """A bias on one sensor of 5 (6) is named in ≥ 99 % (99.5 %) of epochs: measured 99.7 %
    (5, 15σ), 100 % (6, 12σ). At 8σ the test itself detects only 81 % (5) and 90 % (6)
    of epochs at parity_p = 1e-4 (noncentral χ²), whatever the isolation rule."""
    rng = np.random.default_rng(17)
    n, T = axes.shape[0], 20_000
    assert isolability(axes).all()
    for j in range(n):
        sigma = np.full((T, n), 2e-5)
        accel = np.array([0.2, -0.1, 9.81]) @ axes.T + rng.normal(size=(T, n)) * sigma
        accel[:, j] += bias * 2e-5
        r = combine(axes, accel, sigma, parity_p=1e-4)
        assert (r.isolated == j).mean() >= rate, (j, (r.isolated == j).mean())


def test_isolated_sensor_is_the_one_whose_removal_minimises_the_residual():
    rng = np.random.default_rng(23)
    H = random_axes(rng, 6)
    T = 300
    sigma = rng.uniform(0.5, 2.0, size=(T, 6))
    accel = rng.normal(size=(T, 3)) @ H.T + rng.normal(size=(T, 6)) * sigma
    bad = rng.integers(0, 6, size=T)
    accel[np.arange(T), bad] += 10 * sigma[np.arange(T), bad]
    r = combine(H, accel, sigma, parity_p=1e-2)
    assert r.fault.mean() > 0.8
    for t in np.flatnonzero(r.fault):
        leave_out = []
        for i in range(6):
            keep = np.arange(6) != i
            leave_out.append(dense_gls(H[keep], accel[t, keep], sigma[t, keep])[2])
        full = dense_gls(H, accel[t], sigma[t])[2]
        assert r.isolated[t] == int(np.argmin(leave_out))
        # removing sensor i lowers χ² by exactly its statistic t_i²
        np.testing.assert_allclose(full - np.array(leave_out), r.statistic[t], rtol=1e-6)


def test_a_missing_sensor_is_left_out_of_its_epoch():
    rng = np.random.default_rng(29)
    H = DODECAHEDRON
    T = 40
    sigma = rng.uniform(0.5, 2.0, size=(T, 6))
    accel = rng.normal(size=(T, 3)) @ H.T + rng.normal(size=(T, 6)) * sigma
    accel[::4, 1] = np.nan  # sensor 1 missing at every 4th epoch
    valid = np.ones((T, 6), bool)
    valid[1::4, 4] = False  # sensor 4 flagged out at others
    r = combine(H, accel, sigma, valid=valid)
    for t in range(T):
        keep = np.isfinite(accel[t]) & valid[t]
        x, cov, q = dense_gls(H[keep], accel[t, keep], sigma[t, keep])
        np.testing.assert_allclose(r.vector[t], x, atol=1e-12)
        np.testing.assert_allclose(r.covariance[t], cov, rtol=1e-9, atol=1e-14)
        assert r.dof[t] == keep.sum() - 3 and (r.used[t] == keep).all()
        assert r.chi2[t] == pytest.approx(q, rel=1e-9)
        assert np.isnan(r.parity[t]).all() == (not keep.all())
        p = parity_matrix(H[keep]) @ accel[t, keep]  # the subset's own parity vector
        assert r.parity_norm[t] == pytest.approx(np.linalg.norm(p), rel=1e-9)


def test_fewer_than_three_or_coplanar_sensors_give_a_flagged_nan_epoch():
    rng = np.random.default_rng(31)
    H = np.array([[1, 0, 0], [0, 1, 0], [1, 1, 0], [0, 0, 1.0]]) / np.array(
        [[1], [1], [math.sqrt(2)], [1]]
    )
    accel = rng.normal(size=(3, 4))
    sigma = np.ones((3, 4))
    accel[0, [0, 1]] = np.nan  # two present: too few
    accel[1, 3] = np.nan  # the three left are coplanar (all in the x-y plane)
    r = combine(H, accel, sigma)
    assert r.observable.tolist() == [False, False, True]
    assert np.isnan(r.vector[:2]).all() and np.isnan(r.covariance[:2]).all()
    assert (r.dof[:2] == 0).all() and not r.fault[:2].any() and (r.isolated[:2] == -1).all()
    assert not r.used[:2].any()
    assert np.isfinite(r.vector[2]).all() and r.dof[2] == 1
    assert np.isnan(r.parity_norm[:2]).all() and r.parity_norm[2] > 0
    three = combine(np.eye(3), rng.normal(size=(4, 3)), np.ones((4, 3)))
    np.testing.assert_allclose(three.parity_norm, 0.0, atol=1e-15)  # no redundancy


@pytest.mark.parametrize(
    "axes,words",
    [
        ([[1, 0, 0], [0, 1, 0], [1, 1, 0], [1, -1, 0]], "coplanar (condition number"),
        ([[0, 0, 1], [0, 0, 2], [0, 0, -1]], "collinear (condition number"),
        ([[1, 0, 0], [0, 1, 0], [0, 0, 0]], "axis 2 = [0.0, 0.0, 0.0]: a zero-length axis"),
        ([[1, 0, 0], [0, 1, 0], [0, math.inf, 1]], "axis 2 = [0.0, inf, 1.0]: every component"),
        ([[1, 0, 0], [0, 1, 0]], "2 axes: a 3-D vector needs at least 3 sensors"),
        ([1, 0, 0], "need an N×3 array"),
    ],
)
def test_a_geometry_that_does_not_observe_the_vector_is_refused(axes, words):
    with pytest.raises(GeometryError) as exc:
        check_geometry(axes)
    assert words in str(exc.value)
    if "coplanar" in words:
        assert "the acceleration along [0.0, 0.0, 1.0] is unobservable" in str(exc.value)
    with pytest.raises(GeometryError):
        VectorCombiner(axes)


def test_sensors_whose_faults_look_alike_or_are_invisible_are_not_isolated():
    """Three sensors in the x-y plane and two out of it: only the two out-of-plane ones see
    z, so a bias on either moves the parity the same way (parallel parity columns). Four
    in the plane and one on z: the z sensor has no redundancy, its fault is invisible."""
    r2 = math.sqrt(0.5)
    H = np.array([[1, 0, 0], [0, 1, 0], [r2, r2, 0], [r2, 0, r2], [0, r2, r2]])
    assert isolability(H).tolist() == [True, True, True, False, False]
    rng = np.random.default_rng(37)
    accel = rng.normal(size=(2000, 5)) + np.array([0, 0, 9.81]) @ H.T
    accel[:, 3] += 30.0
    r = combine(H, accel, np.ones_like(accel))
    assert r.fault.all() and (r.isolated == -1).all()
    accel[:, 3] -= 30.0
    accel[:, 0] += 30.0
    r = combine(H, accel, np.ones_like(accel))
    assert (r.isolated == 0).mean() > 0.99
    flat = np.array([[1, 0, 0], [0, 1, 0], [r2, r2, 0], [r2, -r2, 0], [0, 0, 1]])
    assert isolability(flat).tolist() == [True, True, True, True, False]
    accel = rng.normal(size=(2000, 5))
    accel[:, 4] += 1e3  # seen by nothing else: the vector takes it, the parity cannot
    r = combine(flat, accel, np.ones_like(accel), parity_p=1e-2)
    assert r.fault.mean() < 0.03 and r.statistic[:, 4].max() == 0.0
    assert np.isfinite(r.statistic).all() and (r.isolated != 4).all()


def test_one_epoch_gives_unbatched_fields_and_bad_shapes_are_refused():
    c = VectorCombiner(cone(5), parity_p=1e-3)
    a = np.array([0.0, 0.0, 9.81]) @ c.axes.T
    r = c(a, np.ones(5))
    assert r.vector.shape == (3,) and r.covariance.shape == (3, 3) and r.parity.shape == (2,)
    assert r.dof == 2 and not r.fault and r.isolated == -1
    np.testing.assert_allclose(r.vector, [0, 0, 9.81], atol=1e-12)
    with pytest.raises(ValueError, match=r"need the same shape \(T, 5\)"):
        c(np.ones((3, 4)), np.ones((3, 4)))
    with pytest.raises(ValueError, match="parity_p = 0.7"):
        VectorCombiner(cone(5), parity_p=0.7)


def test_exclusion_takes_the_vector_from_the_sensors_but_the_isolated_one():
    rng = np.random.default_rng(41)
    H = DODECAHEDRON
    T = 500
    sigma = np.full((T, 6), 1e-4)
    truth = np.array([0.3, -0.2, 9.81])
    accel = truth @ H.T + rng.normal(size=(T, 6)) * sigma
    accel[:, 5] += 3e-3  # 30σ
    r = combine(H, accel, sigma)
    x = combine(H, accel, sigma, exclude_isolated=True)
    assert (r.isolated == 5).all()
    np.testing.assert_array_equal(x.chi2, r.chi2)
    assert not x.used[:, 5].any() and x.used[:, :5].all()
    for t in range(0, T, 50):
        ref, cov, _ = dense_gls(H[:5], accel[t, :5], sigma[t, :5])
        np.testing.assert_allclose(x.vector[t], ref, atol=1e-12)
        np.testing.assert_allclose(x.covariance[t], cov, rtol=1e-9, atol=1e-12 * cov.max())
    # the biased sensor pulls the full fit off by ~15σ of the vector; excluded, it is gone
    err = np.abs(x.vector - truth) / np.sqrt(np.diagonal(x.covariance, axis1=1, axis2=2))
    assert err.max() < 5


def test_the_docstring_examples_run():
    finder = doctest.DocTestFinder()
    tests = [t for t in finder.find(vector, extraglobs={"np": np}) if t.examples]
    assert tests
    runner = doctest.DocTestRunner(optionflags=doctest.NORMALIZE_WHITESPACE)
    for t in tests:
        runner.run(t)
    assert runner.summarize(verbose=False).failed == 0
