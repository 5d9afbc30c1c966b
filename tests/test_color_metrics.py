"""Colour transforms (matedit.core.color) and image metrics (matedit.core.metrics), against external values.

Sources: IEC 61966-2-1 (sRGB curve), ITU-R BT.709 (luminance weights), Wang et al. 2004 (the SSIM formula,
closed form for constant images), Sharma, Wu & Dalal 2005 Table 1 (CIEDE2000 test pairs), Lindbloom's
sRGB -> L*a*b* values. Measured values are noted beside each threshold.
"""
from __future__ import annotations

import numpy as np
import pytest

from matedit.core import color, metrics
from matedit.core.errors import UserError

RNG = np.random.default_rng(0)


# --------------------------------------------------------------------------------------------------------
# Colour
# --------------------------------------------------------------------------------------------------------

def test01_srgb_oetf_known_points():
    # IEC 61966-2-1: 12.92 x below 0.0031308, 1.055 x^(1/2.4) - 0.055 above.
    x = np.array([0.0, 0.0031308, 0.5, 1.0])
    v = color.srgb_oetf(x)
    assert v[0] == 0.0
    assert abs(v[1] - 0.04045) < 1e-6          # measured 0.0404499 (the standard rounds to 0.04045)
    assert abs(v[2] - 0.735357) < 1e-6         # 1.055 * 0.5**(1/2.4) - 0.055 = 0.7353570
    assert abs(v[3] - 1.0) < 1e-12
    # Both branches agree at the cut (the curve is continuous to the standard's rounding).
    lo, hi = color.srgb_oetf(np.array([0.0031308 - 1e-9, 0.0031308 + 1e-9]))
    assert abs(hi - lo) < 1e-6                 # measured 2.9e-9
    assert color.srgb_oetf(np.float32(0.5)).dtype == np.float32


def test02_srgb_eotf_inverts_oetf():
    x = np.linspace(0.0, 1.0, 10001)
    assert np.max(np.abs(color.srgb_eotf(color.srgb_oetf(x)) - x)) < 1e-12  # measured 4.4e-16
    assert abs(color.srgb_eotf(0.735357) - 0.5) < 1e-6


def test03_display_round_trip():
    x = np.linspace(0.0, 1.0, 4097, dtype=np.float32).reshape(-1, 1, 1) * np.ones(3, np.float32)
    back = color.display_inverse(color.display(x))
    assert back.dtype == np.float32
    assert np.max(np.abs(back - x)) < 2e-6     # float32 round trip; measured 6.0e-8
    # With exposure 2 the unclipped range is [0, 0.5].
    half = x * 0.5
    back2 = color.display_inverse(color.display(half, exposure=2.0), exposure=2.0)
    assert np.max(np.abs(back2 - half)) < 2e-6  # measured 3.0e-8


def test04_display_clips_and_never_emits_nan():
    L = np.array([-1.0, 0.25, 2.0, np.nan, np.inf, -np.inf], dtype=np.float32)
    with np.errstate(all="raise"):
        d = color.display(L)
    assert np.all(np.isfinite(d))
    assert d[0] == 0.0 and d[2] == 1.0
    assert d[3] == 0.0 and d[4] == 1.0 and d[5] == 0.0   # NaN -> black, +Inf -> white
    assert abs(d[1] - color.srgb_oetf(0.25)) < 1e-7
    assert color.display(np.float32(0.5), exposure=2.0) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="exposure"):
        color.display(L, exposure=0.0)


def test05_display_inverse_saturated_means_clip_point():
    # A saturated paint (1.0) maps to the clip point 1/exposure: "at least this bright".
    assert color.display_inverse(1.0) == pytest.approx(1.0)
    assert color.display_inverse(1.0, exposure=4.0) == pytest.approx(0.25)
    for bad in (np.array([1.5]), np.array([-0.1]), np.array([np.nan])):
        with pytest.raises(ValueError, match=r"\[0, 1\]"):
            color.display_inverse(bad)


def test06_to_uint8_rounds():
    v = np.array([0.0, 1.0, 0.2, 0.5 / 255, 0.49 / 255, 1.3, -0.2])
    assert color.to_uint8(v).tolist() == [0, 255, 51, 0, 0, 255, 0]   # 0.5/255 -> 0.5 rounds half-even to 0
    assert color.to_uint8(np.array([127.6 / 255])).tolist() == [128]
    with pytest.raises(ValueError, match="NaN"):
        color.to_uint8(np.array([np.nan]))


def test07_parse_hex_color():
    assert color.parse_hex_color("#FF8000") == (1.0, 128 / 255, 0.0)
    assert color.parse_hex_color(" #000000 ") == (0.0, 0.0, 0.0)
    for bad in ("ff8000", "#ff80", "#gg0000", "#ff80001", "", None, 0xFF8000):
        with pytest.raises(UserError) as exc:
            color.parse_hex_color(bad, where="strokes.json: stroke 3")
        assert "strokes.json: stroke 3" in str(exc.value) and "#rrggbb" in str(exc.value)


def test08_luminance_rec709():
    rgb = np.array([[1.0, 1.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(color.luminance(rgb), [1.0, 0.2126, 0.7152, 0.0722], atol=1e-12)
    assert color.luminance(np.ones((4, 5, 3), np.float32)).shape == (4, 5)
    with pytest.raises(ValueError, match="3 channels"):
        color.luminance(np.ones((4, 4)))


# --------------------------------------------------------------------------------------------------------
# relMSE, RMSE: closed forms
# --------------------------------------------------------------------------------------------------------

def test09_relmse_closed_form():
    ref = np.ones((4, 4, 3))
    assert metrics.relmse(ref * 1.1, ref) == pytest.approx(0.01 / 1.01, rel=1e-9)   # (0.1)^2 / (1 + 0.01)
    zero = np.zeros((4, 4, 3))
    assert metrics.relmse(zero + 0.1, zero) == pytest.approx(1.0, rel=1e-9)         # 0.01 / (0 + 0.01)
    assert metrics.relmse(zero + 0.1, zero, eps=0.04) == pytest.approx(0.25, rel=1e-9)
    # Left half error 0.1 on ref 1, right half exact: mean is half.
    test = ref.copy()
    test[:, :2] = 1.1
    assert metrics.relmse(test, ref) == pytest.approx(0.5 * 0.01 / 1.01, rel=1e-9)
    m = np.zeros((4, 4), bool)
    m[:, :2] = True
    assert metrics.relmse(test, ref, mask=m) == pytest.approx(0.01 / 1.01, rel=1e-9)
    assert metrics.relmse(test, ref, mask=~m) == 0.0
    rmap = metrics.relmse_map(test, ref)
    assert rmap.shape == (4, 4)
    np.testing.assert_allclose(rmap[:, :2], 0.01 / 1.01)
    # Channels are averaged: error in one channel of three counts a third.
    one = ref.copy()
    one[..., 1] = 1.1
    np.testing.assert_allclose(metrics.relmse_map(one, ref), 0.01 / 1.01 / 3)


def test10_rmse_closed_form():
    ref = np.zeros((3, 4, 3))
    assert metrics.rmse(ref + 0.3, ref) == pytest.approx(0.3, rel=1e-12)
    test = ref.copy()
    test[0] = 1.0        # 1 row of 3 wrong by 1: sqrt(1/3)
    assert metrics.rmse(test, ref) == pytest.approx(np.sqrt(1 / 3), rel=1e-12)
    m = np.zeros((3, 4), bool)
    m[0, :2] = True
    assert metrics.rmse(test, ref, mask=m) == pytest.approx(1.0)
    assert metrics.rmse(np.ones((5, 5)), np.zeros((5, 5))) == 1.0       # HxW maps work too


def test11_inputs_are_checked_at_the_door():
    a = np.zeros((8, 8, 3))
    with pytest.raises(ValueError, match="same dimensions"):
        metrics.relmse(a, np.zeros((8, 9, 3)))
    bad = a.copy()
    bad[1, 2, 0] = np.nan
    for fn in (metrics.relmse, metrics.rmse, metrics.ssim, metrics.compare):
        with pytest.raises(ValueError, match="NaN/Inf"):
            fn(bad, a)
    with pytest.raises(ValueError, match="HxW"):
        metrics.rmse(a, a, mask=np.ones((8, 9), bool))
    with pytest.raises(ValueError, match="boolean"):
        metrics.rmse(a, a, mask=np.ones((8, 8)))
    with pytest.raises(ValueError, match="no pixels"):
        metrics.rmse(a, a, mask=np.zeros((8, 8), bool))
    with pytest.raises(ValueError, match="HxWx3"):
        metrics.flip(np.zeros((8, 8)), np.zeros((8, 8)))
    with pytest.raises(ValueError, match="at least 7x7"):
        metrics.ssim(np.zeros((5, 5, 3)), np.zeros((5, 5, 3)))


# --------------------------------------------------------------------------------------------------------
# SSIM, FLIP on display images
# --------------------------------------------------------------------------------------------------------

def test12_ssim_identical_and_constant_images_closed_form():
    ref = RNG.random((32, 32, 3)).astype(np.float32)
    assert metrics.ssim(ref, ref) == pytest.approx(1.0, abs=1e-12)
    # Constant display images a, b: variances vanish, so SSIM = (2ab + C1) / (a^2 + b^2 + C1),
    # C1 = (0.01 * data_range)^2 (Wang et al. 2004, eq. 13 with K1 = 0.01).
    a, b = 0.5, 0.6
    ta = np.full((16, 16, 3), color.srgb_eotf(a))
    tb = np.full((16, 16, 3), color.srgb_eotf(b))
    c1 = 1e-4
    expected = (2 * a * b + c1) / (a * a + b * b + c1)      # 0.983609
    assert metrics.ssim(ta, tb) == pytest.approx(expected, abs=1e-6)   # measured |diff| 6e-14
    # More noise, lower SSIM.
    noise = RNG.standard_normal(ref.shape).astype(np.float32)
    s1 = metrics.ssim(np.clip(ref + 0.02 * noise, 0, None), ref)
    s2 = metrics.ssim(np.clip(ref + 0.2 * noise, 0, None), ref)
    assert 1.0 > s1 > s2                                    # measured 0.994 > 0.772


def test13_flip_identical_zero_black_white_high():
    ref = RNG.random((32, 32, 3)).astype(np.float32)
    mean, emap = metrics.flip(ref, ref)
    assert mean == 0.0 and emap.shape == (32, 32) and emap.dtype == np.float32 and emap.max() == 0.0
    mean_bw, emap_bw = metrics.flip(np.zeros((32, 32, 3)), np.ones((32, 32, 3)))
    assert mean_bw > 0.95                                   # measured 0.96739 (67 ppd)
    assert np.all(emap_bw > 0.95)
    # Monotonic in the size of a uniform difference.
    grey = np.full((32, 32, 3), color.srgb_eotf(0.5))
    small = metrics.flip(np.full_like(grey, color.srgb_eotf(0.55)), grey)[0]
    large = metrics.flip(np.full_like(grey, color.srgb_eotf(0.9)), grey)[0]
    assert 0.0 < small < large                              # measured 0.176 < 0.731


def test14_flip_sees_display_srgb():
    # LDR-FLIP is handed display sRGB (flip_evaluator linearises LDR input itself, inputsRGB=True):
    # our radiance call must equal the evaluator on the display images, and differ from feeding it radiance.
    import flip_evaluator

    test = RNG.random((24, 24, 3)).astype(np.float32) * 0.5
    ref = RNG.random((24, 24, 3)).astype(np.float32) * 0.5
    ours, _ = metrics.flip(test, ref)
    _, theirs, _ = flip_evaluator.evaluate(color.display(ref), color.display(test), "LDR", applyMagma=False,
                                           parameters={})
    assert ours == pytest.approx(theirs, abs=1e-7)
    _, on_radiance, _ = flip_evaluator.evaluate(ref, test, "LDR", applyMagma=False, parameters={})
    assert abs(ours - on_radiance) > 1e-3


def test15_mask_restricts_ssim_and_flip():
    ref = RNG.random((32, 32, 3)).astype(np.float32)
    test = ref.copy()
    test[:, 16:] = 0.0                     # right half wrong
    m = np.zeros((32, 32), bool)
    m[:, :8] = True                        # far from the wrong half (more than the 3 px SSIM radius)
    assert metrics.ssim(test, ref, mask=m) == pytest.approx(1.0, abs=1e-9)
    # FLIP's filters reach a little past 8 px; measured 3.2e-4.
    assert metrics.flip(test, ref, mask=m)[0] < 1e-3
    assert metrics.flip(test, ref, mask=~m)[0] > 0.1        # measured 0.704


def test16_compare_standard_set():
    ref = RNG.random((16, 16, 3)).astype(np.float32)
    same = metrics.compare(ref, ref)
    assert same == {"relmse": 0.0, "rmse": 0.0, "ssim": pytest.approx(1.0), "flip": 0.0}
    assert all(type(v) is float for v in same.values())
    worse = metrics.compare(ref * 1.5, ref)
    assert worse["relmse"] > 0 and worse["rmse"] > 0 and worse["ssim"] < 1 and worse["flip"] > 0


# --------------------------------------------------------------------------------------------------------
# CIEDE2000
# --------------------------------------------------------------------------------------------------------

# Sharma, Wu & Dalal (2005), Table 1: L1 a1 b1 L2 a2 b2 ΔE00, all 34 pairs
# (ciede2000testdata.txt from the authors' page, www.ece.rochester.edu/~gsharma/ciede2000/).
SHARMA_2005 = """
50.0000 2.6772 -79.7751 50.0000 0.0000 -82.7485 2.0425
50.0000 3.1571 -77.2803 50.0000 0.0000 -82.7485 2.8615
50.0000 2.8361 -74.0200 50.0000 0.0000 -82.7485 3.4412
50.0000 -1.3802 -84.2814 50.0000 0.0000 -82.7485 1.0000
50.0000 -1.1848 -84.8006 50.0000 0.0000 -82.7485 1.0000
50.0000 -0.9009 -85.5211 50.0000 0.0000 -82.7485 1.0000
50.0000 0.0000 0.0000 50.0000 -1.0000 2.0000 2.3669
50.0000 -1.0000 2.0000 50.0000 0.0000 0.0000 2.3669
50.0000 2.4900 -0.0010 50.0000 -2.4900 0.0009 7.1792
50.0000 2.4900 -0.0010 50.0000 -2.4900 0.0010 7.1792
50.0000 2.4900 -0.0010 50.0000 -2.4900 0.0011 7.2195
50.0000 2.4900 -0.0010 50.0000 -2.4900 0.0012 7.2195
50.0000 -0.0010 2.4900 50.0000 0.0009 -2.4900 4.8045
50.0000 -0.0010 2.4900 50.0000 0.0010 -2.4900 4.8045
50.0000 -0.0010 2.4900 50.0000 0.0011 -2.4900 4.7461
50.0000 2.5000 0.0000 50.0000 0.0000 -2.5000 4.3065
50.0000 2.5000 0.0000 73.0000 25.0000 -18.0000 27.1492
50.0000 2.5000 0.0000 61.0000 -5.0000 29.0000 22.8977
50.0000 2.5000 0.0000 56.0000 -27.0000 -3.0000 31.9030
50.0000 2.5000 0.0000 58.0000 24.0000 15.0000 19.4535
50.0000 2.5000 0.0000 50.0000 3.1736 0.5854 1.0000
50.0000 2.5000 0.0000 50.0000 3.2972 0.0000 1.0000
50.0000 2.5000 0.0000 50.0000 1.8634 0.5757 1.0000
50.0000 2.5000 0.0000 50.0000 3.2592 0.3350 1.0000
60.2574 -34.0099 36.2677 60.4626 -34.1751 39.4387 1.2644
63.0109 -31.0961 -5.8663 62.8187 -29.7946 -4.0864 1.2630
61.2901 3.7196 -5.3901 61.4292 2.2480 -4.9620 1.8731
35.0831 -44.1164 3.7933 35.0232 -40.0716 1.5901 1.8645
22.7233 20.0904 -46.6940 23.0331 14.9730 -42.5619 2.0373
36.4612 47.8580 18.3852 36.2715 50.5065 21.2231 1.4146
90.8027 -2.0831 1.4410 91.1528 -1.6435 0.0447 1.4441
90.9257 -0.5406 -0.9208 88.6381 -0.8985 -0.7239 1.5381
6.7747 -0.2908 -2.4247 5.8714 -0.0985 -2.2286 0.6377
2.0776 0.0795 -1.1350 0.9033 -0.0636 -0.5514 0.9082
"""


def test17_delta_e2000_lab_matches_sharma_2005():
    rows = np.array([[float(v) for v in line.split()] for line in SHARMA_2005.strip().splitlines()])
    assert rows.shape == (34, 7)
    de = metrics.delta_e2000_lab(rows[:, 0:3], rows[:, 3:6])
    # Table values are rounded to 4 decimals; measured max deviation 5e-5.
    np.testing.assert_allclose(de, rows[:, 6], atol=1e-4, rtol=0)
    swapped = metrics.delta_e2000_lab(rows[:, 3:6], rows[:, 0:3])
    np.testing.assert_allclose(swapped, de, atol=1e-12)    # symmetric


def test18_delta_e2000_srgb_path():
    white = np.ones((4, 5, 3))
    de = metrics.delta_e2000(white, white)
    assert de.shape == (4, 5) and np.all(de == 0.0)
    # sRGB red and white through our sRGB path vs the Lab path on published L*a*b* (D65) values:
    # Lindbloom's calculator, sRGB (255, 0, 0) -> (53.2408, 80.0925, 67.2032), white -> (100, 0, 0).
    red = np.array([1.0, 0.0, 0.0])
    via_srgb = float(metrics.delta_e2000(red, np.ones(3)))
    via_lab = float(metrics.delta_e2000_lab([53.2408, 80.0925, 67.2032], [100.0, 0.0, 0.0]))
    # Measured 45.8133 vs 45.8105: skimage's white is not exactly neutral (a* = -0.0025, b* = 0.0047).
    assert via_srgb == pytest.approx(via_lab, abs=1e-2)
    # Black vs white is ΔE00 = 100 exactly (pure lightness difference of 100 at L' mean 50: S_L = 1).
    assert float(metrics.delta_e2000(np.zeros(3), np.ones(3))) == pytest.approx(100.0, abs=1e-3)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        metrics.delta_e2000(np.full(3, 255.0), np.ones(3))


# --------------------------------------------------------------------------------------------------------
# Error maps as images
# --------------------------------------------------------------------------------------------------------

def test19_error_map_image():
    import matplotlib

    magma = matplotlib.colormaps["magma"]
    lo = np.rint(np.array(magma(0.0)[:3]) * 255).astype(np.uint8)
    hi = np.rint(np.array(magma(1.0)[:3]) * 255).astype(np.uint8)
    err = np.array([[0.0, 0.5, 1.0, 3.0]])
    img = metrics.error_map_image(err, vmax=1.0)
    assert img.shape == (1, 4, 3) and img.dtype == np.uint8
    assert img[0, 0].tolist() == lo.tolist() and img[0, 2].tolist() == hi.tolist()
    assert img[0, 3].tolist() == hi.tolist()           # above vmax clips to the top colour
    # Default vmax: 99th percentile of the nonzero errors, so one firefly does not wash the map out.
    e = np.zeros((100, 100))
    e[:50] = 0.1
    e[0, 0] = 1000.0
    assert metrics.robust_max(e) == pytest.approx(0.1)
    img = metrics.error_map_image(e)
    assert img[10, 10].tolist() == hi.tolist() and img[80, 80].tolist() == lo.tolist()
    assert metrics.error_map_image(np.zeros((3, 3)))[1, 1].tolist() == lo.tolist()   # all-zero: no crash
    with pytest.raises(ValueError, match="NaN/Inf"):
        metrics.error_map_image(np.array([[np.nan, 0.0]]))
    with pytest.raises(ValueError, match="HxW map"):
        metrics.error_map_image(np.zeros((3, 3, 3)))


# --------------------------------------------------------------------------------------------------------
# Noise floors
# --------------------------------------------------------------------------------------------------------

def _estimates(mu, sigma, spp, count, rng):
    """``count`` independent Monte Carlo means of ``spp`` samples each, per pixel N(mu, sigma^2)."""
    return [np.clip(mu + rng.standard_normal(mu.shape) * sigma / np.sqrt(spp), 0, None) for _ in range(count)]


def test20_noise_floor_against_independent_estimates():
    """The relMSE floor from two halves of n/2 samples is the relMSE an exact image scores against their
    mean, and half what an independent n-sample estimate scores; FLIP/SSIM of the halves bound what an
    independent n-sample estimate scores (closed form + independent draws, not the halves themselves)."""
    rng = np.random.default_rng(7)
    yy, xx = np.mgrid[0:64, 0:64] / 64.0
    mu = np.stack([0.2 + 0.6 * xx, 0.3 + 0.4 * yy, 0.5 + 0 * xx], axis=2)
    sigma, n = 0.3, 64
    a, b, other = _estimates(mu, sigma, n // 2, 2, rng) + _estimates(mu, sigma, n, 1, rng)
    ref = (a + b) / 2
    fl = metrics.noise_floor(a, b, spp_a=n // 2, spp_b=n // 2)
    assert set(fl) == set(metrics.compare(ref, ref))
    expected = float(np.mean(sigma ** 2 / n / (mu ** 2 + metrics.RELMSE_EPS)))    # closed form of Var(ref)/(mu^2+eps)
    assert abs(fl["relmse"] / expected - 1) < 0.05                                 # measured ratio 1.005
    exact = metrics.relmse(mu, ref)                                                # an exact image against ref
    assert abs(exact / fl["relmse"] - 1) < 0.1                                     # measured 1.06 (ref in the denominator)
    pt = metrics.compare(other, ref)                                               # path tracing at the ref's spp
    assert abs(pt["relmse"] / fl["relmse"] - 2) < 0.2                              # measured 2.07
    assert pt["flip"] <= fl["flip"] and pt["ssim"] >= fl["ssim"]                   # measured 0.094 <= 0.121, 0.45 >= 0.31
    assert metrics.at_floor("flip", pt["flip"], fl["flip"]) and metrics.at_floor("ssim", pt["ssim"], fl["ssim"])
    assert abs(fl["rmse"] ** 2 / float(np.mean(sigma ** 2 / n)) - 1) < 0.05        # measured 0.984
    # Unequal halves: the n_a n_b / n^2 weight keeps the estimate of Var(ref) unbiased.
    a3, = _estimates(mu, sigma, n // 4, 1, rng)
    b3, = _estimates(mu, sigma, 3 * n // 4, 1, rng)
    fl3 = metrics.noise_floor(a3, b3, spp_a=n // 4, spp_b=3 * n // 4)
    assert abs(fl3["relmse"] / expected - 1) < 0.08                                # measured 1.03


def test21_at_floor_rule():
    assert metrics.at_floor("relmse", 1.9e-3, 1e-3) and not metrics.at_floor("relmse", 2.1e-3, 1e-3)
    assert metrics.at_floor("ssim", 0.985, 0.99) and not metrics.at_floor("ssim", 0.97, 0.99)
    assert not metrics.at_floor("flip", 0.01, 0.0) and not metrics.at_floor("flip", 0.01, None)
    assert not metrics.at_floor("flip", 0.01, float("nan"))
    with pytest.raises(ValueError, match="spp_a"):
        metrics.halves_relmse(np.ones((2, 2)), np.ones((2, 2)), np.ones((2, 2)), spp_a=0)
