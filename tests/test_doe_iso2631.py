"""ISO 2631-1 Wk weighting against the standard's Table 3 values; RMS and VDV of sines."""

import numpy as np
import pytest
import scipy.signal

from halfcar.doe import iso2631

# ISO 2631-1:1997 Table 3, Wk weighting factors x 1000 at one-third-octave bands.
TABLE3_WK = {0.1: 31.2, 0.2: 121, 0.5: 418, 1.0: 482, 2.0: 531, 4.0: 967, 5.0: 1039,
             6.3: 1054, 8.0: 1036, 10.0: 988, 12.5: 902, 16.0: 768, 20.0: 636, 31.5: 405,
             50.0: 246, 80.0: 132}


@pytest.mark.parametrize("f,w", sorted(TABLE3_WK.items()))
def test_analog_wk_matches_table(f, w):
    assert iso2631.wk_magnitude(f) * 1000 == pytest.approx(w, rel=0.01)


@pytest.mark.parametrize("fs,rtol", [(500.0, 0.02), (1000.0, 0.01)])
def test_digital_wk_matches_table_in_body_band(fs, rtol):
    # Bilinear warping grows towards Nyquist; the body modes sit below ~20 Hz.
    fr = np.array([f for f in TABLE3_WK if f <= 31.5])
    _, h = scipy.signal.sosfreqz(iso2631.wk_sos(fs), worN=fr, fs=fs)
    np.testing.assert_allclose(np.abs(h) * 1000, [TABLE3_WK[f] for f in fr], rtol=rtol)


def test_weighted_rms_and_vdv_of_a_sine():
    fs, f, amp, T = 500.0, 4.0, 2.0, 40.0
    t = np.arange(int(T * fs)) / fs
    a = amp * np.sin(2 * np.pi * f * t)
    w = iso2631.wk_magnitude(f)
    aw = iso2631.wk_filter(a, fs)[int(10 * fs):]  # steady state
    assert np.sqrt(np.mean(aw ** 2)) == pytest.approx(amp * w / np.sqrt(2), rel=0.01)
    # VDV of a steady sine: (int (A w sin)^4 dt)^(1/4) = A w (3 T / 8)^(1/4).
    Ts = aw.size / fs
    assert (np.sum(aw ** 4) / fs) ** 0.25 == pytest.approx(amp * w * (3 * Ts / 8) ** 0.25,
                                                           rel=0.01)
    # Batched over a leading axis gives the same per-row result.
    both = iso2631.vdv(np.stack([a, 2 * a]), fs)
    assert both[1] == pytest.approx(2 * both[0], rel=1e-12)


def test_low_sample_rate_rejected():
    with pytest.raises(ValueError, match="sample rate"):
        iso2631.wk_sos(100.0)
