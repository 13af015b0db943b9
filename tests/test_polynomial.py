import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from pip_native import kernels, reference

KNOTS = np.arange(6.0)
EVAL = np.arange(1, 26) * 0.2


@pytest.mark.parametrize("derivative", [0, 1, 2])
@pytest.mark.parametrize("knots", [KNOTS, np.array([0.0, 0.4, 1.0, 1.7, 2.5, 3.1, 4.0, 5.0, 6.2])])
def test_fit_parity(rng, knots, derivative):
    w = rng.normal(scale=20.0, size=(50, knots.size, 2))
    a = kernels.quintic_fit(knots, w, EVAL, derivative)
    b = reference.quintic_fit(knots, w, EVAL, derivative)
    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)
    m = kernels.quintic_fit_matrix(knots, EVAL, derivative)
    np.testing.assert_allclose(m, reference.quintic_fit_matrix(knots, EVAL, derivative), rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(np.einsum("tk,bkd->btd", m, w), a, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("dims", [1, 2, 3, 4])
def test_fit_dims_and_float32(rng, dims):
    w = rng.normal(scale=20.0, size=(30, 6, dims))
    a64 = kernels.quintic_fit(KNOTS, w, EVAL)
    np.testing.assert_allclose(a64, reference.quintic_fit(KNOTS, w, EVAL), rtol=1e-9, atol=1e-9)
    a32 = kernels.quintic_fit(KNOTS, w, EVAL, dtype=np.float32)
    assert a32.dtype == np.float32
    np.testing.assert_allclose(a32, reference.quintic_fit(KNOTS, w, EVAL, dtype=np.float32), rtol=1e-6, atol=1e-5)
    np.testing.assert_allclose(a32, a64, rtol=1e-6, atol=1e-5)


def test_fit_one_axis_and_empty(impl):
    w = np.arange(12.0).reshape(2, 6)
    out = impl.quintic_fit(KNOTS, w, EVAL)
    assert out.shape == (2, 25)
    assert impl.quintic_fit(KNOTS, np.zeros((0, 6, 2)), EVAL).shape == (0, 25, 2)
    assert impl.quintic_fit(KNOTS, w, np.zeros(0)).shape == (2, 0)


def test_exact_quintic_is_reproduced(rng):
    c = rng.normal(size=6)
    t = np.array([0.0, 0.7, 1.3, 2.0, 3.1, 4.2, 5.0])
    p = np.polynomial.polynomial.polyval(t, c)
    out = kernels.quintic_fit(t, p[None, :, None], EVAL, 0)[0, :, 0]
    np.testing.assert_allclose(out, np.polynomial.polynomial.polyval(EVAL, c), rtol=1e-8, atol=1e-8)
    vel = kernels.quintic_fit(t, p[None, :, None], EVAL, 1)[0, :, 0]
    np.testing.assert_allclose(
        vel, np.polynomial.polynomial.polyval(EVAL, np.polynomial.polynomial.polyder(c)), rtol=1e-7, atol=1e-7
    )


finite = st.floats(-1e3, 1e3, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(arrays(np.float64, (8,), elements=finite), st.integers(6, 8))
def test_property_pinned_point(values, k):
    knots = np.linspace(0.0, 5.0, k)
    w = values[:k]
    out = kernels.quintic_fit(knots, w[None, :], np.array([0.0]), 0)
    assert abs(out[0, 0] - w[0]) <= 1e-9 * max(1.0, abs(w).max())
    if k == 6:  # six knots: the quintic interpolates every waypoint
        np.testing.assert_allclose(
            kernels.quintic_fit(knots, w[None, :], knots, 0)[0], w, atol=1e-7 * max(1.0, abs(w).max())
        )


def test_bvp_boundary_conditions(rng):
    b = 40
    start = rng.normal(size=(b, 3)) * [10, 5, 1]
    end = rng.normal(size=(b, 3)) * [50, 5, 1]
    dur = rng.uniform(0.5, 6.0, size=b)
    c5 = kernels.quintic_bvp(start, end, dur)
    np.testing.assert_allclose(c5, reference.quintic_bvp(start, end, dur), rtol=1e-8, atol=1e-8)
    c4 = kernels.quartic_bvp(start, end[:, 1:], dur)
    np.testing.assert_allclose(c4, reference.quartic_bvp(start, end[:, 1:], dur), rtol=1e-8, atol=1e-8)
    for d in range(3):
        at0 = np.array([kernels.poly_eval(c5[i : i + 1], [0.0], d)[0, 0] for i in range(b)])
        atT = np.array([kernels.poly_eval(c5[i : i + 1], [dur[i]], d)[0, 0] for i in range(b)])
        np.testing.assert_allclose(at0, start[:, d], atol=1e-9)
        np.testing.assert_allclose(atT, end[:, d], rtol=1e-7, atol=1e-7)
        if d >= 1:
            atT4 = np.array([kernels.poly_eval(c4[i : i + 1], [dur[i]], d)[0, 0] for i in range(b)])
            np.testing.assert_allclose(atT4, end[:, d], rtol=1e-7, atol=1e-7)


@pytest.mark.parametrize("derivative", [0, 1, 2])
def test_eval_parity_and_hold(rng, derivative):
    c = rng.normal(size=(20, 6))
    dur = rng.uniform(1.0, 4.0, size=20)
    t = np.linspace(0, 5, 26)
    for d in (None, dur):
        np.testing.assert_allclose(
            kernels.poly_eval(c, t, derivative, d), reference.poly_eval(c, t, derivative, d), rtol=1e-9, atol=1e-9
        )
    held = kernels.poly_eval(c, t, derivative, dur)
    after = t[None, :] > dur[:, None]
    if derivative == 2:
        assert np.all(held[after] == 0.0)
    if derivative == 1:  # constant velocity after the duration: the velocity at the duration itself
        v_end = np.array([kernels.poly_eval(c[i : i + 1], [dur[i]], 1)[0, 0] for i in range(20)])
        np.testing.assert_allclose(held, np.where(after, v_end[:, None], held), rtol=0, atol=0)
        assert after.any()
        np.testing.assert_allclose(held[after], np.broadcast_to(v_end[:, None], held.shape)[after], rtol=1e-12)


@pytest.mark.parametrize(
    "call, exc, message",
    [
        (
            lambda k: k.quintic_fit(np.arange(5.0), np.zeros((1, 5, 2)), EVAL),
            ValueError,
            "`knot_times` has 5 entries; a quintic needs at least 6",
        ),
        (
            lambda k: k.quintic_fit(KNOTS, np.zeros((1, 5, 2)), EVAL),
            ValueError,
            r"`waypoints` must have shape \(B, 6, D\)",
        ),
        (lambda k: k.quintic_fit(KNOTS[::-1], np.zeros((1, 6, 2)), EVAL), ValueError, "strictly increasing"),
        (lambda k: k.quintic_fit(KNOTS, np.full((1, 6, 2), np.nan), EVAL), ValueError, "`waypoints` has a non-finite"),
        (
            lambda k: k.quintic_fit(KNOTS, np.zeros((1, 6, 2), dtype=complex), EVAL),
            TypeError,
            "`waypoints` must hold real",
        ),
        (lambda k: k.quintic_fit(KNOTS, np.zeros(6), EVAL), ValueError, "`waypoints` must have 2 or 3 dimensions"),
        (lambda k: k.quintic_fit(KNOTS, np.zeros((1, 6)), EVAL, 3), ValueError, "`derivative` must be 0, 1 or 2"),
        (lambda k: k.quintic_fit(KNOTS, np.zeros((1, 6)), EVAL, dtype=np.int32), TypeError, "`dtype` must be float64"),
        (
            lambda k: k.quintic_bvp(np.zeros((2, 3)), np.zeros((2, 2)), [1, 1]),
            ValueError,
            r"`end` must have shape \(2, 3\)",
        ),
        (lambda k: k.quintic_bvp(np.zeros((2, 3)), np.zeros((2, 3)), [1, 0]), ValueError, "`duration` must be > 0"),
        (
            lambda k: k.quartic_bvp(np.zeros((1, 3)), np.zeros((1, 2)), [np.inf]),
            ValueError,
            "`duration` has a non-finite",
        ),
        (lambda k: k.poly_eval(np.zeros((2, 0)), [0.0]), ValueError, "`coeffs` must have at least one"),
        (lambda k: k.poly_eval(np.zeros((2, 3)), [0.0], 0, [1.0]), ValueError, r"`duration` must have shape \(2,\)"),
    ],
)
def test_contracts(impl, call, exc, message):
    with pytest.raises(exc, match=message):
        call(impl)


def test_cpp_validates_without_wrapper():
    from pip_native import _core

    with pytest.raises(ValueError, match="`knot_times` has 3 entries; a quintic needs at least 6"):
        _core.quintic_fit_matrix(np.arange(3.0), np.arange(3.0), 0)
    with pytest.raises(ValueError, match="`waypoints` has 5 values per plan; expected 6 knots x 1 dims"):
        _core.quintic_fit_into(np.arange(6.0), np.zeros((1, 5)), 1, np.arange(3.0), 0, np.zeros((1, 3)))
    with pytest.raises(ValueError, match=r"`out` has shape \(1, 2\); expected \(1, 3\)"):
        _core.quintic_fit_into(np.arange(6.0), np.zeros((1, 6)), 1, np.arange(3.0), 0, np.zeros((1, 2)))


def test_out_buffer(rng):
    w = rng.normal(size=(7, 6, 2))
    out = np.full((7, 25, 2), np.nan, dtype=np.float32)
    res = kernels.quintic_fit(KNOTS, w, EVAL, dtype=np.float32, out=out)
    assert res is out
    np.testing.assert_allclose(out, reference.quintic_fit(KNOTS, w, EVAL), rtol=1e-6, atol=1e-5)
    for bad in (
        np.zeros((7, 25, 2)),
        np.zeros((7, 25, 3), np.float32),
        np.zeros((7, 2, 25), np.float32).swapaxes(1, 2),
    ):
        with pytest.raises(ValueError, match="`out` must be a writeable C-contiguous float32"):
            kernels.quintic_fit(KNOTS, w, EVAL, dtype=np.float32, out=bad)


def test_pip_fast_path_matches_generic_path(rng):
    # 6 knots x 25 steps x 2 axes at times not symmetric about the middle one take the hand-vectorised map; 7 plans
    # with 3 axes padded away take the generic one: the same values, bit for bit.
    w = rng.normal(scale=30.0, size=(9, 6, 2))
    uneven = EVAL.copy()
    uneven[3] += 0.01
    fast = kernels.quintic_fit(KNOTS, w, uneven)
    w4 = np.concatenate([w, np.zeros((9, 6, 2))], axis=2)
    generic = kernels.quintic_fit(KNOTS, w4, uneven)[:, :, :2]
    np.testing.assert_array_equal(fast, generic)
    np.testing.assert_allclose(fast, reference.quintic_fit(KNOTS, w, uneven), rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("derivative", [0, 1, 2])
@pytest.mark.parametrize(
    "knots, times",
    [
        (KNOTS, EVAL),  # the PiP plan
        (np.array([0.0, 0.7, 1.3, 2.0, 3.1, 4.2]), EVAL),  # uneven knots
        (KNOTS, np.linspace(-1.0, 7.0, 25)),  # extrapolated on both sides
        (KNOTS + 1e3, EVAL[::-1] + 1e3),  # far from 0, descending
    ],
)
def test_pip_symmetric_path_matches_generic_path(rng, knots, times, derivative):
    # At times symmetric about the middle one the PiP plan is evaluated from its Taylor coefficients there (another
    # factorisation of the same map): the generic path's and the twin's values within the parity tolerance, float32
    # too, and a NaN waypoint still refused.
    w = rng.normal(scale=30.0, size=(9, 6, 2))
    fast = kernels.quintic_fit(knots, w, times, derivative)
    w4 = np.concatenate([w, np.zeros((9, 6, 2))], axis=2)
    generic = kernels.quintic_fit(knots, w4, times, derivative)[:, :, :2]
    np.testing.assert_allclose(fast, generic, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(fast, reference.quintic_fit(knots, w, times, derivative), rtol=1e-9, atol=1e-9)
    f32 = kernels.quintic_fit(knots, w, times, derivative, dtype=np.float32)
    np.testing.assert_array_equal(f32, fast.astype(np.float32))
    w[4, 2, 1] = np.nan
    with pytest.raises(ValueError, match="`waypoints` has a non-finite"):
        kernels.quintic_fit(knots, w, times, derivative)


def test_fit_follows_changed_times(rng):
    """The checked times and the expanded map are remembered by value: new values (the caller's array changed in
    place, other times of the same shape, another derivative or dims) are never served the old map."""
    w = rng.normal(scale=20.0, size=(9, 6, 2))
    knots = KNOTS.copy()
    first = kernels.quintic_fit(knots, w, EVAL)
    knots[1:] *= 1.5  # same array, new values
    for d in (0, 1, 0):
        np.testing.assert_allclose(
            kernels.quintic_fit(knots, w, EVAL, d), reference.quintic_fit(knots, w, EVAL, d), rtol=1e-9, atol=1e-9
        )
    np.testing.assert_allclose(kernels.quintic_fit(KNOTS, w, EVAL), first, rtol=0, atol=0)
    np.testing.assert_allclose(
        kernels.quintic_fit(KNOTS, w[..., 0], EVAL), reference.quintic_fit(KNOTS, w[..., 0], EVAL), rtol=1e-9, atol=1e-9
    )
    ev = EVAL.copy()
    ev[3] += 0.05
    np.testing.assert_allclose(
        kernels.quintic_fit(KNOTS, w, ev), reference.quintic_fit(KNOTS, w, ev), rtol=1e-9, atol=1e-9
    )
    bad = KNOTS.copy()
    bad[2] = bad[1]  # a remembered shape with values that fail the checks still fails them
    with pytest.raises(ValueError, match="strictly increasing"):
        kernels.quintic_fit(bad, w, EVAL)


@pytest.mark.parametrize("n", [1, 2, 3, 5, 64, 257])
def test_fit_pip_plan_every_batch_size(rng, n):
    """The PiP plan's hand-blocked path (6 knots, 2 axes), float64 and float32, for batch sizes around its
    vector widths, and a non-finite waypoint anywhere in the batch named."""
    w = rng.normal(scale=30.0, size=(n, 6, 2))
    want = reference.quintic_fit(KNOTS, w, EVAL)
    np.testing.assert_allclose(kernels.quintic_fit(KNOTS, w, EVAL), want, rtol=1e-9, atol=1e-9)
    got32 = kernels.quintic_fit(KNOTS, w, EVAL, dtype=np.float32)
    np.testing.assert_allclose(got32, want.astype(np.float32), rtol=1e-6, atol=1e-5)
    w[n - 1, 5, 1] = np.inf
    with pytest.raises(ValueError, match="`waypoints` has a non-finite"):
        kernels.quintic_fit(KNOTS, w, EVAL)


def test_poly_eval_no_rows_with_huge_column_count():
    """0 rows may declare any number of coefficients (the array holds no data): an empty result, as the twin
    gives, not a scratch row of 2**40 doubles (a MemoryError found by the hostile fuzz)."""
    c = np.empty((0, 2**40))
    t = np.array([0.2, 1.8, 3.4, 5.0])
    for d in (0, 1, 2):
        got = kernels.poly_eval(c, t, d, np.array([]))
        assert got.shape == (0, 4) == reference.poly_eval(c, t, d, np.array([])).shape
