"""collision_probability: C++ kernel against its NumPy twin, against the exact triangle mass (Owen's T), against
Monte Carlo with many samples, limits (point masses, far and deep means) and bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import owens_t

from pip_native import kernels as K
from pip_native import reference as R
from pip_native.reference import risk as twin

EGO, OTHER = (4.5, 1.9), (4.0, 1.8)


def _scene(rng, p, m, t, per_plan=False):
    a = np.stack([rng.normal(0, 2, (p, t)), rng.normal(0, 3, (p, t)), rng.uniform(-3, 3, (p, t))], -1)
    lead = (p, m, t) if per_plan else (m, t)
    b = np.stack([rng.normal(0, 2, lead), rng.normal(0, 3, lead), rng.uniform(-3, 3, lead)], -1)
    cov = np.stack([rng.uniform(0.05, 2, lead), rng.uniform(0.05, 3, lead), rng.uniform(-0.95, 0.95, lead)], -1)
    return a, b, cov


@pytest.mark.parametrize("per_plan", [False, True])
def test_kernel_matches_twin(per_plan):
    rng = np.random.default_rng(1)
    a, b, cov = _scene(rng, 3, 4, 7, per_plan)
    size_b = np.tile(OTHER, (4, 1))
    got = K.collision_probability(a, EGO, b, size_b, cov)
    want = R.collision_probability(a, EGO, b, size_b, cov)
    assert got.shape == (3, 4, 7)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-14)
    assert 0.05 < got.mean() < 0.95  # the scene exercises the quadrature, not only the rejects


@pytest.fixture
def risk_paths():
    """The quadratures this machine and build can run ("portable", and "avx2" where the CPU has it); the
    kernel's own choice restored after the test."""
    from pip_native import _core

    paths = ["portable"] + (["avx2"] if _core._risk_path("avx2") == "avx2" else [])
    try:
        yield paths
    finally:
        _core._risk_path("avx2")


def test_quadrature_paths_agree_bit_for_bit_and_with_the_twin(risk_paths, monkeypatch):
    """The AVX2 quadrature (8 abscissas in two vectors, its own exp and cos) computes the same operations in the
    same order as the scalar one: equal bits, both within rounding of the twin (np.expm1 / math.cos), on a scene
    whose triangles take every branch: near edges (in s, with the tails in 1 / s), the angle (d in [4, 6)), the
    far angle only (d >= 6)."""
    from pip_native import _core

    rng = np.random.default_rng(11)
    p, m, t = 4, 6, 9
    a = np.stack([rng.normal(0, 1.5, (p, t)), rng.normal(0, 4, (p, t)), rng.uniform(-3, 3, (p, t))], -1)
    b = np.stack([rng.normal(0, 3, (m, t)), rng.normal(0, 6, (m, t)), rng.uniform(-3, 3, (m, t))], -1)
    cov = np.stack(
        [10 ** rng.uniform(-1.5, 0.5, (m, t)), 10 ** rng.uniform(-1.5, 0.7, (m, t)), rng.uniform(-0.9, 0.9, (m, t))],
        -1,
    )
    size_b = np.tile(OTHER, (m, 1))
    seen = []
    triangle = twin.triangle

    def spy(d, lo, hi):
        seen.append((d, lo, hi))
        return triangle(d, lo, hi)

    monkeypatch.setattr(twin, "triangle", spy)
    want = R.collision_probability(a, EGO, b, size_b, cov)
    d, lo, hi = np.array(seen).T
    assert ((d < 4) & ((hi > 2) | (lo < -2))).sum() > 50  # edges in s with a tail in 1 / s
    assert ((d < 4) & (hi <= 2) & (lo >= -2)).sum() > 10  # in s only
    assert ((d >= 4) & (d < 6)).sum() > 50  # in the angle
    assert (d >= 6).sum() > 50  # the angle alone
    got = {}
    for path in risk_paths:
        assert _core._risk_path(path) == path
        got[path] = K.collision_probability(a, EGO, b, size_b, cov)
        np.testing.assert_allclose(got[path], want, rtol=0, atol=1e-14)
    assert 0.05 < (got["portable"] > 1e-3).mean() < 0.95
    for path in risk_paths:
        np.testing.assert_array_equal(got[path], got["portable"])


def test_risk_path_hook_refuses_other_names():
    from pip_native import _core

    with pytest.raises(ValueError, match="`limit` must be"):
        _core._risk_path("sse2")
    assert _core._risk_path() in ("avx2", "portable")


def test_shared_equals_per_plan():
    rng = np.random.default_rng(2)
    a, b, cov = _scene(rng, 3, 2, 5)
    size_b = np.tile(OTHER, (2, 1))
    shared = K.collision_probability(a, EGO, b, size_b, cov)
    per_plan = K.collision_probability(a, EGO, np.stack([b] * 3), size_b, np.stack([cov] * 3))
    np.testing.assert_array_equal(shared, per_plan)


def _exact_triangle(d, a, b):
    """The triangle's mass from Owen's T: integral of exp(-d^2 / (2 cos^2)) over the angle = 2 pi T(d, tan)."""

    def f(s):
        return math.atan2(s, d) / (2 * math.pi) - math.copysign(owens_t(d, abs(s) / d), s)

    return f(b) - f(a)


def test_triangle_quadrature_against_owens_t():
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(3000):
        d = 10 ** rng.uniform(-4, 1.1)
        a, b = np.sort(rng.standard_cauchy(2) * 10 ** rng.uniform(-2, 3))
        worst = max(worst, abs(twin.triangle(d, a, b) - _exact_triangle(d, a, b)))
    assert worst < 2e-7


def test_against_monte_carlo():
    """Many samples of b's centre through first_collision (the same closed boxes): every step within 4.5 standard
    errors of the Monte Carlo estimate (2e5 samples: at most 5e-3 absolute)."""
    rng = np.random.default_rng(4)
    a, b, cov = _scene(rng, 2, 3, 5)
    size_b = np.tile(OTHER, (3, 1))
    got = K.collision_probability(a, EGO, b, size_b, cov)
    n = 200_000
    for p in range(2):
        for m in range(3):
            for t in range(5):
                sx, sy, rho = cov[m, t]
                centre = rng.multivariate_normal(b[m, t, :2], [[sx * sx, rho * sx * sy], [rho * sx * sy, sy * sy]], n)
                poses = np.concatenate([centre, np.full((n, 1), b[m, t, 2])], axis=1)[:, None]
                mc = (K.first_collision(a[p, t][None, None], EGO, poses, np.tile(OTHER, (n, 1)))[0] >= 0).mean()
                se = math.sqrt(max(mc * (1 - mc), 1e-6) / n)
                assert abs(got[p, m, t] - mc) < max(4.5 * se, 1e-4), (p, m, t, got[p, m, t], mc)


def test_aligned_boxes_closed_form():
    """Axis-aligned boxes and an uncorrelated Gaussian: the Minkowski sum is a rectangle, the mass a product of
    normal CDF differences (exercises the parallel faces' edges)."""
    from scipy.stats import norm

    a = np.array([[[0.0, 0.0, math.pi / 2]]])
    for mx, my, sx, sy in [(0.3, 2.0, 0.4, 1.5), (2.5, -4.0, 0.2, 2.0), (0.0, 0.0, 1.0, 1.0)]:
        b = np.array([[[mx, my, math.pi / 2]]])
        got = K.collision_probability(a, EGO, b, [OTHER], np.array([[[sx, sy, 0.0]]]))[0, 0, 0]
        hx, hy = 0.5 * (EGO[1] + OTHER[1]), 0.5 * (EGO[0] + OTHER[0])
        want = (norm.cdf((hx - mx) / sx) - norm.cdf((-hx - mx) / sx)) * (
            norm.cdf((hy - my) / sy) - norm.cdf((-hy - my) / sy)
        )
        assert got == pytest.approx(want, abs=2e-6)


def test_limits():
    a = np.zeros((1, 3, 3))
    b = np.array([[[0.5, 0.5, 0.2], [100.0, 0.0, 0.0], [4.3, 0.0, 0.0]]])
    tiny = np.zeros((1, 3, 3))
    got = K.collision_probability(a, EGO, b, [OTHER], tiny)[0, 0]
    # sigma 0: the indicator of first_collision's overlap (touching at x = 4.25 + 0.05 -> 4.3 is just outside)
    assert got.tolist() == [1.0, 0.0, float(K.first_collision(a[:, 2:], EGO, b[:, 2:], [OTHER])[0, 0] >= 0)]
    wide = np.tile([50.0, 50.0, 0.0], (1, 3, 1))
    spread = K.collision_probability(a, EGO, b, [OTHER], wide)[0, 0]
    assert np.all(spread < 0.01) and np.all(spread > 0)
    rho = np.tile([1.0, 2.0, 1.0], (1, 3, 1))  # |rho| = 1 is clamped, not an error
    assert np.all(np.isfinite(K.collision_probability(a, EGO, b, [OTHER], rho)))


def test_empty():
    assert K.collision_probability(
        np.zeros((0, 4, 3)), EGO, np.zeros((2, 4, 3)), np.ones((2, 2)), np.zeros((2, 4, 3))
    ).shape == (0, 2, 4)
    assert K.collision_probability(
        np.zeros((2, 0, 3)), EGO, np.zeros((1, 0, 3)), np.ones((1, 2)), np.zeros((1, 0, 3))
    ).shape == (2, 1, 0)


@pytest.mark.parametrize("fn", [K.collision_probability, R.collision_probability], ids=["cpp", "twin"])
@pytest.mark.parametrize(
    "cov,match",
    [
        (np.array([[[-0.1, 1.0, 0.0]]]), "negative sigma"),
        (np.array([[[0.1, 1.0, 1.5]]]), "outside"),
        (np.array([[[np.nan, 1.0, 0.0]]]), "non-finite"),
        (np.zeros((1, 1, 2)), "must have shape"),
        (np.zeros((2, 1, 3)), "must have shape"),
    ],
)
def test_bad_cov(fn, cov, match):
    with pytest.raises(ValueError, match=match):
        fn(np.zeros((1, 1, 3)), EGO, np.zeros((1, 1, 3)), [OTHER], cov)


def test_raw_core_checks():
    from pip_native import _core

    a, b = np.zeros((1, 3)), np.zeros((1, 3))
    with pytest.raises(ValueError, match="b_cov"):
        _core.collision_probability(a, np.ones((1, 2)), b, np.ones((1, 2)), np.zeros((1, 6)), 1, False)
    with pytest.raises(ValueError, match="negative sigma"):
        _core.collision_probability(a, np.ones((1, 2)), b, np.ones((1, 2)), np.array([[-1.0, 0, 0]]), 1, False)
    with pytest.raises(ValueError, match="rho"):
        _core.collision_probability(a, np.ones((1, 2)), b, np.ones((1, 2)), np.array([[1.0, 1, 2]]), 1, False)
    with pytest.raises(ValueError, match="threads"):
        _core.collision_probability(a, np.ones((1, 2)), b, np.ones((1, 2)), np.zeros((1, 3)), 1, False, 0)
    with pytest.raises(ValueError, match="threads"):
        _core.collision_probability(a, np.ones((1, 2)), b, np.ones((1, 2)), np.zeros((1, 3)), 1, False, 257)


@pytest.mark.parametrize("per_plan", [False, True])
def test_threads_give_the_same_result(per_plan):
    # Enough plans that the kernel splits them (blocks of plans per thread), and counts that do not divide them
    rng = np.random.default_rng(5)
    a, b, cov = _scene(rng, 37, 6, 25, per_plan)
    size_b = np.tile(OTHER, (6, 1))
    one = K.collision_probability(a, EGO, b, size_b, cov)
    assert (one > 0).mean() > 0.2
    for threads in (2, 3, 8, 37, 256):
        np.testing.assert_array_equal(K.collision_probability(a, EGO, b, size_b, cov, threads=threads), one)
    np.testing.assert_allclose(one, R.collision_probability(a, EGO, b, size_b, cov), rtol=0, atol=1e-14)


@pytest.mark.parametrize(
    "threads, error, match",
    [
        (0, ValueError, ">= 1"),
        (257, ValueError, "at most 256"),
        (1.5, TypeError, "integer"),
        (True, TypeError, "number"),
        ("2", TypeError, "number"),
    ],
)
def test_bad_threads(threads, error, match):
    with pytest.raises(error, match=match):
        K.collision_probability(
            np.zeros((1, 1, 3)), EGO, np.zeros((1, 1, 3)), [OTHER], np.ones((1, 1, 3)) * 0.5, threads=threads
        )


@pytest.mark.parametrize("fn", [K.collision_probability, R.collision_probability], ids=["cpp", "twin"])
@pytest.mark.parametrize(
    "which, size", [("a_size", (4.0, np.finfo(float).max)), ("a_size", (1e5, 2.0)), ("b_size", [(2e4, 1.0)])]
)
def test_astronomical_boxes_are_refused(fn, which, size):
    # (a width of 1.8e308 m gave NaN, a length of it 0: both silent; found by tests/hostile's fuzzing)
    args = dict(a_poses=np.zeros((1, 2, 3)), a_size=EGO, b_poses=np.zeros((1, 2, 3)), b_size=[OTHER])
    args[which] = size
    with pytest.raises(ValueError, match=f"`{which}` has .* box sizes above 10000 m are not supported"):
        fn(**args, b_cov=np.full((1, 2, 3), 0.5))
    args[which] = np.minimum(np.asarray(size), 1e4)  # 10 km: taken, and an overlap but for the tails across
    assert (fn(**args, b_cov=np.full((1, 2, 3), 0.5)) > 0.99).all()


@pytest.mark.parametrize("fn", [K.collision_probability, R.collision_probability], ids=["cpp", "twin"])
def test_huge_sigmas_count_as_1e12_m(fn):
    # (a sigma of 1.8e308 m gave NaN) a Gaussian spread over 1e12 m or more leaves no mass on two cars' boxes
    rng = np.random.default_rng(6)
    a, b, cov = _scene(rng, 2, 3, 4)
    size_b = np.tile(OTHER, (3, 1))
    for big in (1e12, 1e200, np.finfo(float).max):
        c = cov.copy()
        c[0, :, 0] = big
        c[1, :, 1] = big
        got = fn(a, EGO, b, size_b, c)
        assert np.isfinite(got).all() and (got[:, :2] < 1e-10).all()
        np.testing.assert_array_equal(got, fn(a, EGO, b, size_b, np.where(c > 1e12, 1e12, c)))
