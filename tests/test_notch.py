"""The notch's line finder (core/notch.py): its spectra are the DFT's power, its median a sort's."""
import numpy as np

from mav_ahrs.core import notch
from mav_ahrs.core.state import new_state


def test_the_spectra_are_the_dft_power_of_the_windowed_ring():
    st = new_state()[0]
    notch.notch_reset(st)
    rng = np.random.default_rng(1)
    t = np.arange(notch.NOTCH_N) / 25.0
    st.nt_ring[:] = rng.normal(size=(notch.NOTCH_N, 3)) + 0.5 * np.sin(2 * np.pi * 7.3 * t)[:, None]
    st.nt_head = 17.0  # the ring's oldest sample is row 17
    notch._spectra(st)
    for axis in range(3):
        x = np.roll(st.nt_ring[:, axis], -17)
        x = (x - x.mean()) * st.nt_win
        want = np.abs(np.fft.fft(x)[1:notch.NOTCH_N // 2]) ** 2
        got = st.nt_pow[axis, 1:notch.NOTCH_N // 2]
        assert np.allclose(got, want, rtol=1e-12, atol=1e-12 * want.max())


def test_the_median_is_the_sorted_middle():
    rng = np.random.default_rng(0)
    for trial in range(300):
        n = int(rng.integers(1, 64))
        a = rng.normal(size=n) if trial % 3 else rng.integers(0, 4, n).astype(float)  # ties too
        k = int(rng.integers(0, n))
        assert notch._kth(a.copy(), n, k) == np.sort(a)[k]
