"""LED timecode: the renderer (hw_mocks.leds) against the layout, and render -> decode
round trips (sync.timecode): codes never wrong when valid, straddles flagged, exposure
times to a few µs."""

import math

import numpy as np
import pytest

from firmware_proto import timecode as TC
from hw_mocks.leds import PanelRenderer, lit_times_ns
from sync.errors import SyncError
from sync.panel import LedLevels, PixelLayout, measure, spot_images
from sync.timecode import TimecodeDecoder, code_offsets, decode, unwrap_codes, unwrap_sequence

T240 = 4166667
RATES = (30, 60, 120, 240, 360, 500)
_DECODERS = {}


def decoder(period, **kw):
    key = (period, tuple(sorted(kw.items())))
    if key not in _DECODERS:
        _DECODERS[key] = TimecodeDecoder(period, **kw)
    return _DECODERS[key]


def majority(seq, a, b, period):
    """(code shown for most of [a, b], fraction of the exposure under other codes, its period)."""
    ov = {p: min(b, (p + 1) * period) - max(a, p * period)
          for p in range(math.floor(a / period), math.ceil(b / period))}
    p = max(ov, key=ov.get)
    return (seq + p) % TC.CODE_MOD, 1 - ov[p] / (b - a), p


# ---------------------------------------------------------------- renderer


def _lit_by_steps(seq, a, b, period):
    """Lit time of each LED from led_states, one sample per phase step (the panel only
    changes at step boundaries), each weighted by the step's overlap with [a, b]."""
    out = np.zeros(TC.N_LEDS)
    bounds = TC.phase_boundaries_ns(period)
    for p in range(math.floor(a / period), math.ceil(b / period)):
        if seq + p < 0:
            continue
        for i in range(TC.PHASE_STEPS):
            lo, hi = max(a, p * period + bounds[i]), min(b, p * period + bounds[i + 1])
            if hi > lo:
                out += np.array(TC.led_states(seq + p, bounds[i], period)) * (hi - lo)
    return out


@pytest.mark.parametrize("seq,a,b,period", [
    (5, 100e3, 900e3, T240),  # inside one period
    (5, 3.9e6, 5.1e6, T240),  # across edge 6
    (255, -300e3, 700e3, T240),  # negative trigger delay: the code of strobe 254 first
    (0, -300e3, 700e3, T240),  # before the run the panel is dark
    (9, 1.5e6, 4.7e6, 2000000),  # over two edges at 500 Hz
])
def test_lit_times_match_layout(seq, a, b, period):
    exact = lit_times_ns(seq, a, b, period)
    stepped = _lit_by_steps(seq, a, b, period)
    assert np.allclose(exact, stepped, rtol=0, atol=1e-6), np.round(exact - stepped)
    assert exact[TC.REF_OFF] == 0
    run_start = max(a, -seq * period)
    assert exact[TC.REF_ON] == pytest.approx(b - run_start)


def test_render_shape_levels_and_no_saturation():
    r = PanelRenderer()
    rng = np.random.default_rng(0)
    img = r(3, 0.0, 2000e3, T240, rng)
    assert img.shape == (24, 160) and img.dtype == np.uint8
    assert img.max() < 250 and img.min() > 0  # black 16, full scale 200, 2 DN noise
    lv = measure(img)
    assert lv.background_dn == pytest.approx(16, abs=0.3)
    assert lv.levels[TC.REF_ON] == pytest.approx(200, abs=1.5)
    assert lv.levels[TC.REF_OFF] == pytest.approx(0, abs=1.5)
    assert lv.pixel_sigma_dn == pytest.approx(2.0, rel=0.15)
    # Same seed, same image; spots are blurred squares summing to their area.
    assert np.array_equal(r(3, 0.0, 2000e3, T240, np.random.default_rng(1)),
                          r(3, 0.0, 2000e3, T240, np.random.default_rng(1)))
    assert np.allclose(spot_images(PixelLayout()).sum(axis=(1, 2)), 36.0, atol=1e-6)


def test_dn_per_us_and_gains():
    r = PanelRenderer(dn_per_us=0.1, gains=np.linspace(0.9, 1.1, TC.N_LEDS))
    lv = r.levels(1, 0.0, 1000e3, T240)
    assert lv[TC.REF_ON] == pytest.approx(100 * (0.9 + 0.2 / 18))
    with pytest.raises(ValueError):
        PanelRenderer(gains=[1.0] * 3)


# ---------------------------------------------------------------- round trips


def _cases(rng, n, rates, delay_us=(0, 2000), exposure_us=(100, 2000)):
    for _ in range(n):
        period = round(1e9 / rates[rng.integers(len(rates))])
        e = rng.uniform(exposure_us[0], min(exposure_us[1], 0.95 * period / 1e3)) * 1e3
        a = rng.uniform(*delay_us) * 1e3
        yield int(rng.integers(0, 1 << 20)), a, a + e, period


def test_round_trip_codes_never_wrong_and_straddles_flagged():
    """Random runs over 30..500 Hz, delays 0..2000 µs, exposures 100..2000 µs (and at most
    95 % of the period), σ = 2 DN at full scale 200 DN."""
    rng = np.random.default_rng(20261212)
    r = PanelRenderer()
    clean = clean_valid = straddled = 0
    for seq, a, b, period in _cases(rng, 700, RATES):
        rd = decoder(period).read(r(seq, a, b, period, rng))
        code, minority, p = majority(seq, a, b, period)
        if rd.valid:
            assert rd.seq == code, (seq, a, b, period, rd)
            assert minority < 0.3, (seq, a, b, period, rd)
        if minority >= 0.3:
            straddled += 1
            assert not rd.valid and rd.straddle
            # The earlier of the two codes, with the window relative to its edge.
            assert rd.seq == (seq + math.floor(a / period)) % TC.CODE_MOD
            if math.isfinite(rd.start_us):
                assert rd.start_us * 1e3 == pytest.approx(a - math.floor(a / period) * period, abs=20e3)
        if minority < 0.2:
            clean += 1
            clean_valid += rd.valid
    assert straddled > 20 and clean > 400
    assert clean_valid == clean  # a frame clear of the edges always decodes


def test_exposure_offset_accuracy_240hz():
    """The measured figure: |start error| p99 (and end) at 240 Hz, σ = 2 DN, full scale 200 DN."""
    rng = np.random.default_rng(7)
    r = PanelRenderer(noise_dn=2.0, full_scale_dn=200.0)
    dec = decoder(T240)
    err = []
    for seq, a, b, period in _cases(rng, 500, (240,)):
        rd = dec.read(r(seq, a, b, period, rng))
        assert rd.valid and rd.seq == seq % TC.CODE_MOD
        err.append((rd.start_us - a / 1e3, rd.end_us - b / 1e3, rd.start_sigma_us))
    err = np.array(err)
    p99 = np.percentile(np.abs(err[:, :2]), 99, axis=0)
    assert p99[0] <= 10.0 and p99[1] <= 10.0, p99
    assert np.median(np.abs(err[:, 0])) <= 2.5
    assert abs(np.mean(err[:, 0])) < 0.5  # unbiased
    assert 0.5 < np.median(err[:, 2]) < 4  # stated sigmas of the right size


@pytest.mark.parametrize("rate", RATES)
def test_noiseless_levels_are_exact(rate):
    """With exact LED levels the window comes back to well under a ns in every regime:
    inside a period, across the half period, across an edge (straddle)."""
    period = round(1e9 / rate)
    dec = decoder(period)
    rng = np.random.default_rng(rate)
    sig = np.full(TC.N_LEDS, 0.3)
    for _ in range(20):
        e = rng.uniform(3 * dec.step_ns, 0.9 * period)
        a = rng.uniform(0, period)
        r = PanelRenderer()
        lv = LedLevels(r.levels(77, a, a + e, period), sig, 16.0, 2.0)
        rd = dec.read_levels(lv)
        p = math.floor(a / period) if rd.straddle else majority(77, a, a + e, period)[2]
        assert rd.start_us * 1e3 == pytest.approx(a - p * period, abs=0.5), (a, e, rd)
        assert rd.end_us * 1e3 == pytest.approx(a + e - p * period, abs=0.5), (a, e, rd)
        assert rd.chi2 < 1e-3


def test_straddle_window_relative_to_earlier_edge():
    dec = decoder(T240)
    r = PanelRenderer()
    rng = np.random.default_rng(3)
    for after in (0.35, 0.5, 0.65):
        e = 1000e3
        a = T240 - (1 - after) * e
        rd = dec.read(r(41, a, a + e, T240, rng))
        assert not rd.valid and rd.straddle and rd.seq == 41
        assert "straddles" in rd.reason
        assert rd.start_us == pytest.approx(a / 1e3, abs=10) and rd.end_us == pytest.approx((a + e) / 1e3, abs=10)
    # A sliver past the edge is below tau: valid, the majority code, the window past T.
    rd = dec.read(r(41, T240 - 980e3, T240 + 20e3, T240, rng))
    assert rd.valid and rd.seq == 41 and rd.end_us == pytest.approx(T240 / 1e3 + 20, abs=10)
    # Negative trigger delay: starts before strobe 42's edge, mostly after it.
    rd = dec.read(r(42, -50e3, 950e3, T240, rng))
    assert rd.valid and rd.seq == 42 and rd.start_us == pytest.approx(-50, abs=10)


def test_dead_code_led_never_gives_a_wrong_valid_code():
    gains = np.ones(TC.N_LEDS)
    gains[TC.CODE0 + 3] = 0.0  # an LED that never lights
    r = PanelRenderer(gains=gains)
    dec = decoder(T240)
    rng = np.random.default_rng(11)
    valid = 0
    for seq in range(0, 512, 3):
        rd = dec.read(r(seq, 200e3, 1200e3, T240, rng))
        if rd.valid:
            valid += 1
            assert rd.seq == seq % 256
        elif TC.code_bits(seq) >> 3 & 1:
            assert "parity" in rd.reason
    assert 0 < valid < 171


def test_led_gain_mismatch_is_corrected_by_gains():
    gains = 1 + 0.1 * np.random.default_rng(5).standard_normal(TC.N_LEDS)
    gains[TC.REF_OFF] = 1.0
    r = PanelRenderer(gains=gains)
    rng = np.random.default_rng(6)
    dec = TimecodeDecoder(T240, gains=gains)
    errs = []
    for seq, a, b, period in _cases(rng, 60, (240,)):
        rd = dec.read(r(seq, a, b, period, rng))
        assert rd.valid and rd.seq == seq % 256
        errs.append(rd.start_us - a / 1e3)
    assert np.percentile(np.abs(errs), 95) < 10


def test_short_exposure_needs_a_hint():
    period = round(1e9 / 30)  # steps of 130 µs: a 150 µs exposure holds no whole step
    r = PanelRenderer()
    rng = np.random.default_rng(2)
    img = r(9, 1000e3, 1150e3, period, rng)
    rd = decoder(period).read(img)
    assert rd.valid and rd.seq == 9
    assert math.isnan(rd.start_us) and "exposure_hint_us" in rd.reason
    rd = decoder(period, exposure_hint_us=150.0).read(img)
    assert rd.valid and rd.end_us - rd.start_us == pytest.approx(150)
    assert rd.start_us == pytest.approx(1000, abs=40)


def test_dark_or_foreign_images():
    dec = decoder(T240)
    rng = np.random.default_rng(0)
    dark = np.clip(16 + 2 * rng.standard_normal((24, 160)), 0, 255).astype(np.uint8)
    rd = dec.read(dark)
    assert not rd.valid and rd.seq == -1 and "dark" in rd.reason and math.isnan(rd.start_us)
    with pytest.raises(SyncError, match="160 x 24"):
        dec.read(np.zeros((30, 160), np.uint8))
    # Camera exposing before the run: panel dark too.
    rd = dec.read(PanelRenderer()(0, -2000e3, -1000e3, T240, rng))
    assert not rd.valid and "dark" in rd.reason


def test_decoder_callable_and_options():
    r = PanelRenderer()
    img = r(300, 500e3, 1500e3, T240, np.random.default_rng(4))
    code, valid, a, b = decoder(T240)(img)
    assert (code, valid) == (300 % 256, True) and a == pytest.approx(500, abs=10)
    rd = decode(img, T240, zero_offset_ns=2500)
    assert rd.start_us == pytest.approx(a + 2.5)
    with pytest.raises(SyncError):
        TimecodeDecoder(8000)  # too short for 256 steps
    with pytest.raises(SyncError):
        TimecodeDecoder(T240, tau=0.6)
    with pytest.raises(SyncError):
        TimecodeDecoder(T240, gains=[1.0] * 5)
    with pytest.raises(SyncError):
        PixelLayout(width=100)


def test_mock_camera_renderer_signature():
    """PanelRenderer is a hw_mocks.cameras.Renderer: (code_seq, start_ns, end_ns, period_ns, rng)."""
    from hw_mocks.cameras import Renderer  # noqa: F401  (the type it stands for)

    render = PanelRenderer()
    img = render(12, 20_000, 520_000, T240, np.random.default_rng(0))
    assert img.shape == (24, 160)


# ---------------------------------------------------------------- sequence helpers


def test_unwrap_codes_and_offsets():
    expected = np.arange(1000, 1600, 7)
    codes = expected % 256
    assert np.array_equal(unwrap_codes(codes, expected), expected)
    slipped = (expected + 3) % 256
    assert np.array_equal(unwrap_codes(slipped, expected), expected + 3)
    valid = np.ones(len(codes), bool)
    valid[5] = False
    off = code_offsets(slipped, valid, expected)
    assert np.isnan(off[5]) and np.all(off[np.arange(len(off)) != 5] == 3)
    c = codes.copy()
    c[2] = -1
    assert unwrap_codes(c, expected)[2] == -1
    with pytest.raises(SyncError):
        unwrap_codes([300], [0])
    with pytest.raises(SyncError):
        unwrap_codes([1, 2], [0])


def test_unwrap_sequence():
    seqs = np.array([250, 251, 253, 256, 300, 301, 420, 421])
    codes = seqs % 256
    valid = np.ones(len(seqs), bool)
    valid[3] = False
    out = unwrap_sequence(codes, valid)
    assert np.isnan(out[3])
    assert np.array_equal(out[valid], seqs[valid])
    assert np.all(np.isnan(unwrap_sequence([1, 2], [False, False])))


def test_read_batch_matches_read():
    r = PanelRenderer()
    rng = np.random.default_rng(8)
    dec = decoder(T240)
    imgs = np.stack([r(s, 100e3 * s, 100e3 * s + 700e3, T240, rng) for s in range(12)]
                    + [np.full((24, 160), 16, np.uint8)])
    code, valid, start, end = dec.read_batch(imgs)
    for i, img in enumerate(imgs):
        assert (code[i], valid[i]) == dec.read(img).as_tuple()[:2]
        assert np.allclose([start[i], end[i]], dec.read(img).as_tuple()[2:], equal_nan=True)
    assert code.dtype == np.int64 and valid.dtype == bool
    assert valid[:12].all() and not valid[12] and code[12] == -1 and np.isnan(start[12])
    assert np.allclose(start[:12], 100 * np.arange(12), atol=10)
    with pytest.raises(SyncError):
        dec.read_batch(imgs[0])


def test_read_codes_batch_never_gives_a_wrong_valid_code():
    # Random windows across edges at 240 Hz: the fast code-only path agrees with the full
    # decoder wherever both read a code, and reads every window that lies inside one period.
    import numpy as np
    from hw_mocks.leds import PanelRenderer
    from sync.timecode import TimecodeDecoder

    rng = np.random.default_rng(11)
    period = round(1e9 / 240)
    dec = TimecodeDecoder(period)
    render = PanelRenderer()
    n = 1500
    ks = np.arange(5, 5 + n)
    start = rng.uniform(-0.2 * period, 1.5 * period, n)
    length = rng.uniform(100e3, 2000e3, n)
    imgs = np.stack([render.render(int(k), int(a), int(a + b), period, rng) for k, a, b in zip(ks, start, length)])
    code, valid = dec.read_codes_batch(imgs)
    inside = np.floor(start / period) == np.floor((start + length) / period)
    truth = (ks + np.floor(start / period).astype(int)) % 256
    assert np.all(valid[inside]) and np.all(code[inside] == truth[inside])
    full_code, full_valid, _, _ = dec.read_batch(imgs[:200])
    both = full_valid & valid[:200]
    assert np.array_equal(full_code[both], code[:200][both])
    assert np.all(valid[:200][full_valid])  # what the full decoder reads, the fast one reads too
