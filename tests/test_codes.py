"""Shape codes: storage round trip, old handles, validation, and interpolation's meaning."""

from __future__ import annotations

import io

import numpy as np
import pytest

from wavediff.models.inference.codes import ShapeCode, interpolate, lerp, slerp


def test_round_trip_with_and_without_offset() -> None:
    z, off = np.arange(4, dtype=np.float32), np.linspace(-1, 1, 6, dtype=np.float32)
    for code in (ShapeCode(z), ShapeCode(z, off)):
        back = ShapeCode.from_bytes(code.to_bytes())
        np.testing.assert_array_equal(back.z, code.z)
        assert (back.offset is None) == (code.offset is None)
        if code.offset is not None:
            np.testing.assert_array_equal(back.offset, code.offset)


def test_a_bare_npy_latent_still_loads_and_bad_bytes_raise() -> None:
    buf = io.BytesIO()
    np.save(buf, np.ones(3))
    code = ShapeCode.from_bytes(buf.getvalue())
    assert code.offset is None and code.z.dtype == np.float32 and code.z.tolist() == [1, 1, 1]
    buf = io.BytesIO()
    np.savez(buf, w=np.ones(3))
    with pytest.raises(ValueError, match="'z'"):
        ShapeCode.from_bytes(buf.getvalue())
    with pytest.raises(ValueError):
        ShapeCode.from_bytes(b"not numpy")


def test_check_names_what_does_not_fit() -> None:
    good = ShapeCode(np.zeros(4, np.float32), np.zeros(6, np.float32))
    assert good.check(4, 6) is None
    assert "latent" in good.check(5, 6) and "offsets" in good.check(4, 7)
    assert "non-finite" in ShapeCode(np.array([np.nan, 0, 0, 0], np.float32)).check(4, 6)


def test_linear_path_is_the_linear_path_of_the_projections() -> None:
    """The projections are affine in z, so lerp of (z, offset) = lerp of W·z + b + offset."""
    rng = np.random.default_rng(0)
    w, b = rng.standard_normal((6, 4)), rng.standard_normal(6)
    a = ShapeCode(rng.standard_normal(4).astype(np.float32), rng.standard_normal(6).astype(np.float32))
    c = ShapeCode(rng.standard_normal(4).astype(np.float32))  # no offset: counts as zero
    proj = lambda k: w @ k.z + b + (k.offset if k.offset is not None else 0)  # noqa: E731
    for alpha in (0.0, 0.3, 1.0):
        np.testing.assert_allclose(proj(interpolate(a, c, alpha)), lerp(proj(a), proj(c), alpha), atol=1e-5)
    assert interpolate(c, c, 0.5).offset is None


def test_slerp_keeps_norm_between_and_moves_only_z_on_the_sphere() -> None:
    a, b = np.array([1.0, 0.0]), np.array([0.0, 2.0])
    mid = slerp(a, b, 0.5)
    assert np.isclose(np.linalg.norm(mid), 1.5) and np.allclose(slerp(a, b, 0.0), a)
    ca, cb = ShapeCode(a, np.zeros(2)), ShapeCode(b, np.ones(2))
    half = interpolate(ca, cb, 0.5, "slerp")
    np.testing.assert_allclose(half.z, mid, atol=1e-6)
    np.testing.assert_allclose(half.offset, [0.5, 0.5])
    with pytest.raises(ValueError):
        interpolate(ca, cb, 0.5, "cubic")


def test_noise_round_trips_is_checked_and_is_slerped() -> None:
    rng = np.random.default_rng(1)
    na, nb = (rng.standard_normal((1, 3, 3, 3)).astype(np.float32) for _ in range(2))
    a, b = ShapeCode(np.zeros(4, np.float32), noise=na), ShapeCode(np.ones(4, np.float32), noise=nb)
    back = ShapeCode.from_bytes(a.to_bytes())
    np.testing.assert_array_equal(back.noise, na)
    assert back.offset is None and ShapeCode.from_bytes(ShapeCode(a.z).to_bytes()).noise is None
    assert a.check(4, 6, 3) is None and "noise" in a.check(4, 6, 4)
    assert "non-finite" in ShapeCode(a.z, noise=np.full((1, 3, 3, 3), np.inf, np.float32)).check(4, 6, 3)
    np.testing.assert_allclose(interpolate(a, b, 0.0).noise, na, atol=1e-6)
    np.testing.assert_allclose(interpolate(a, b, 1.0).noise, nb, atol=1e-6)
    mid = interpolate(a, b, 0.5, "linear").noise  # slerped whatever the code's method: the norm holds
    mean_norm = (np.linalg.norm(na) + np.linalg.norm(nb)) / 2
    assert np.isclose(np.linalg.norm(mid), mean_norm, rtol=1e-5)
    assert np.linalg.norm((na + nb) / 2) < 0.9 * mean_norm  # what a lerp would have given
    assert interpolate(a, ShapeCode(b.z), 0.5).noise is None  # one side without x_T: none
