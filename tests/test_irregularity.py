import itertools
import math

import numpy as np
import pytest
from scipy import signal

from railbridge.errors import InputError
from railbridge.irregularity import (
    fra_spectrum,
    german_psd,
    german_spectrum,
    harmonic_profiles,
    profile_std,
    read_profile_csv,
)


@pytest.mark.parametrize(("quality", "published_mm"), [(0.0, 1.14), (0.5, 1.55), (1.0, 1.87)])
def test_profile_std_matches_paper(quality, published_mm):
    # Paper §2.5: 1.14 / 1.55 / 1.87 mm; the issue allows 2 % averaged over many profiles.
    prof = harmonic_profiles(german_spectrum(quality), 200, seed=7)
    std = profile_std(prof, length=2000.0, step=0.1)
    assert std.mean() * 1e3 == pytest.approx(published_mm, rel=0.02)


def test_generated_psd_matches_spectrum():
    # Welch estimate averaged over 100 profiles against S(Omega) / (2 pi) per rad/m.
    spec = german_spectrum(1.0)
    prof = harmonic_profiles(spec, 100, seed=11)
    dx = 0.1
    x = np.arange(0.0, 8192 * dx * 4, dx)
    r = prof.evaluate(x)
    f, pxx = signal.welch(r, fs=1 / dx, nperseg=8192, axis=0)  # one-sided, per cycle/m
    omega = 2 * math.pi * f
    est = pxx.mean(axis=1) / (2 * math.pi)  # per rad/m
    target = spec.variance_factor * german_psd(omega, 1.0)
    band = (omega > 0.2) & (omega < 2.5)
    ratio = est[band] / target[band]
    # Welch with 100 x 13 segments: ~3 % scatter per bin; the band average within 5 %.
    assert np.median(ratio) == pytest.approx(1.0, rel=0.05)
    assert np.all((ratio > 0.7) & (ratio < 1.4))


def test_profiles_reproducible_and_independent_of_count():
    spec = german_spectrum(0.5)
    a = harmonic_profiles(spec, 5, seed=42)
    b = harmonic_profiles(spec, 3, seed=42, first_profile=2)
    np.testing.assert_array_equal(a.phase[2:], b.phase)
    c = harmonic_profiles(spec, 5, seed=43)
    assert not np.allclose(a.phase, c.phase)


def test_derivatives_consistent():
    prof = harmonic_profiles(german_spectrum(1.0), 2, seed=1)
    x = np.linspace(0, 50, 50001)
    r, rp, rpp = (prof.evaluate(x, d) for d in range(3))
    np.testing.assert_allclose(np.gradient(r, x, axis=0)[1:-1], rp[1:-1], atol=1e-6)
    np.testing.assert_allclose(np.gradient(rp, x, axis=0)[1:-1], rpp[1:-1], atol=2e-4)


def test_fra_classes_ordered():
    stds = [math.sqrt(fra_spectrum(c).variance()) for c in range(1, 7)]
    assert all(a > b for a, b in itertools.pairwise(stds))
    with pytest.raises(InputError):
        fra_spectrum(7)


def test_csv_profile(tmp_path):
    p = tmp_path / "p.csv"
    p.write_text("x,r\n-10,0\n0,0.001\n10,0.002\n40,0\n")
    prof = read_profile_csv(p, "linear")
    np.testing.assert_allclose(prof.evaluate(np.array([5.0]))[:, 0], [0.0015])
    np.testing.assert_allclose(prof.evaluate(np.array([5.0]), 1)[:, 0], [1e-4])
    bad = tmp_path / "bad.csv"
    bad.write_text("x,r\n0,0\n0,1\n")
    with pytest.raises(InputError, match="increasing"):
        read_profile_csv(bad)
    with pytest.raises(InputError, match="not found"):
        read_profile_csv(tmp_path / "missing.csv")


def _german_integral(om, qr):
    # S = Qr Wc^2 / ((Wr^2 + W^2)(Wc^2 + W^2)) = Qr Wc^2/(Wc^2 - Wr^2) [1/(Wr^2+W^2) - 1/(Wc^2+W^2)]
    wc, wr = 0.8246, 0.0206
    return qr * wc**2 / (wc**2 - wr**2) * (np.arctan(om / wr) / wr - np.arctan(om / wc) / wc)


def _fra_integral(om, av):
    # S = k Av Wc^2 / (W^2 (W^2 + Wc^2)) = k Av [1/W^2 - 1/(W^2 + Wc^2)]
    wc = 0.8245
    return 0.25 * av * (-1.0 / om - np.arctan(om / wc) / wc)


@pytest.mark.parametrize("quality", [0.0, 0.5, 1.0])
def test_german_variance_matches_closed_form_integral(quality):
    spec = german_spectrum(quality)
    lo, hi = spec.band
    qr = 5.923e-7 + quality * (15.861e-7 - 5.923e-7)
    exact = (_german_integral(hi, qr) - _german_integral(lo, qr)) / (2 * math.pi)
    assert spec.variance() == pytest.approx(exact, rel=1e-6)  # trapezoid on 2e5 points


@pytest.mark.parametrize("track_class", [1, 4, 6])
def test_fra_variance_matches_closed_form_and_profiles(track_class):
    spec = fra_spectrum(track_class)
    lo, hi = spec.band
    av = {1: 1.2107, 4: 0.5376, 6: 0.0339}[track_class] * 1e-4
    exact = _fra_integral(hi, av) - _fra_integral(lo, av)
    assert spec.variance() == pytest.approx(exact, rel=1e-4)
    # Sampled profiles carry that variance (the harmonic sum is a J-point quadrature
    # of the steep 1/Omega^4 spectrum: within 5 % for J = 4000 over 3000 m).
    prof = harmonic_profiles(spec, 40, 4000, seed=3)
    std = profile_std(prof, length=3000.0, step=0.2).mean()
    assert std == pytest.approx(math.sqrt(exact), rel=0.05)


def test_grid_synthesis_equals_direct_sum():
    """The chirp z-transform on a uniform grid equals the direct harmonic sum (to 1e-9 of
    each derivative's standard deviation), at an offset, unaligned grid."""
    from railbridge.irregularity import german_spectrum, harmonic_profiles

    prof = harmonic_profiles(german_spectrum(0.5), 7, harmonics=1000, seed=11)
    x0, h, n = -123.456, 0.0311, 5000
    grid = prof.evaluate_grid(x0, h, n)
    x = x0 + h * np.arange(n)
    for d in range(3):
        direct = prof.evaluate(x, d)
        assert np.abs(grid[d] - direct).max() < 1e-9 * direct.std()


def test_proportional_profiles_finds_the_multiples():
    """Qualities drawn with the same phases are multiples of each other by sqrt(Qr ratio);
    independent draws, or the same phases under another spectrum's shape, are not."""
    from railbridge.irregularity import (
        GERMAN_QR0,
        GERMAN_QR1,
        fra_spectrum,
        proportional_profiles,
        stack_profiles,
    )

    seed = np.random.SeedSequence(4, spawn_key=(0,))
    parts = [harmonic_profiles(german_spectrum(a), 5, 200, seed) for a in (0.0, 0.5, 1.0)]
    distinct, index, scale = proportional_profiles(stack_profiles(parts))
    assert distinct.n_profiles == 5
    np.testing.assert_array_equal(distinct.phase, parts[0].phase)
    np.testing.assert_array_equal(index, np.tile(np.arange(5), 3))
    qr = GERMAN_QR0 + np.array([0.0, 0.5, 1.0]) * (GERMAN_QR1 - GERMAN_QR0)
    np.testing.assert_allclose(scale, np.repeat(np.sqrt(qr / qr[0]), 5), rtol=1e-14)
    assert np.all(scale[:5] == 1.0)  # the distinct ones exactly

    other = harmonic_profiles(german_spectrum(1.0), 5, 200, np.random.SeedSequence(4, spawn_key=(1,)))
    distinct, index, scale = proportional_profiles(stack_profiles([parts[0], other]))
    assert distinct.n_profiles == 10 and np.all(scale == 1.0)

    wl = german_spectrum(1.0).wavelengths
    fra = harmonic_profiles(fra_spectrum(6, wl), 5, 200, seed)  # same phases, another shape
    distinct, _, _ = proportional_profiles(stack_profiles([parts[0], fra]))
    assert distinct.n_profiles == 10

    zero = parts[0].scaled(0.0)
    distinct, index, scale = proportional_profiles(stack_profiles([parts[0], zero]))
    assert distinct.n_profiles == 5 and np.all(scale[5:] == 0.0)
