"""Option ``sensor.gyro_notch_min_ratio``: a notch on a vibration line in the gyro (not in the paper).

A logged or streamed gyro at 25-100 Hz carries the motors' vibration aliased down to a few hertz: ArduPilot
Copter 4.7 SITL's 25 Hz IMU log has a line at 7.3 Hz on x, 0.38 rad/s RMS, standing about 46 dB above the median of
its spectrum.  Integrated, a line of amplitude A at f is an attitude oscillation of A/(2πf) — 0.67° there — that the
airframe does not have.  ArduPilot's harmonic notch removes the motor line from the raw gyro on board; this does
the same for the samples we get, with the line found from the data:

* every NOTCH_HOP samples (once NOTCH_N are held, IMU rate ≤ ``gyro_notch_max_rate_hz``), each axis's power is
  evaluated on the bins k fs/NOTCH_N (a 128-point FFT of a Hann-windowed ring of the raw rates, two axes in one
  complex transform) between NOTCH_FMIN_HZ and 0.45 fs;
* a bin whose power is more than ``gyro_notch_min_ratio`` times the median bin's is a vibration line: that axis
  gets a second-order notch there (RBJ, Q = NOTCH_Q); one below a quarter of the ratio releases it.  A vehicle's
  own motion is broadband: over the real Copter 3.3 flight (49 Hz) the strongest bin of any 128-sample window
  stands at most 1374× (31 dB) above the median, 99 % of windows below 1069×; the Copter 4.7 SITL line stands
  38 000× (46 dB) in the median window.  10⁴ (40 dB) sits between the two; chosen looking at these two logs, it
  takes copter47's roll from 0.44 to 0.28° (in-sample for that ratio).
* and only a line whose attitude oscillation A/(2πf) is at most ``gyro_notch_max_att_deg`` (2°): the amplitude
  from its bin (a Hann-windowed sine of amplitude A has |X_k| = A N / 4).  Vibration integrates to a fraction of
  a degree (the SITL line 0.67°, the simulator's aliased propeller line 1.0°); a hand's or a vehicle's own
  oscillating rotation to tens of degrees.  Without this test, BROAD decimated to 57 Hz (held out) had its hand-held
  oscillating rotations notched — trial 07 2.75 → 117°, the mean 2.70 → 20.7° —; with it the mean is 2.70, as with
  no notch at all (the default's column of ``python benchmarks/generalization.py --ablation``, section 6; the
  comparison itself from a /tmp script).  On by default since issue 20's last session.
The rates fed to the filter are the notched ones; the spike test and the alignment see the raw samples.
"""
from __future__ import annotations

import math

from ._jit import njit

# the ring of raw rates, the bins' power per axis and a sorted copy (scratch), each axis's notch (Hz, 0 = none), its
# biquad; the Hann window, the FFT's real and imaginary parts (scratch), its twiddles and bit-reversed indices (FilterState fields this module owns; core/state.py collects them)
STATE_FIELDS = [
    ("nt_ring", "f8", (128, 3)), ("nt_head", "f8"), ("nt_count", "f8"), ("nt_since", "f8"), ("nt_pow", "f8", (3, 64)),
    ("nt_med", "f8", 64), ("nt_f", "f8", 3), ("nt_coef", "f8", (3, 5)), ("nt_mem", "f8", (3, 4)), ("n_notch", "f8"),
    ("nt_win", "f8", 128), ("nt_x", "f8", 128), ("nt_y", "f8", 128), ("nt_tw", "f8", (64, 2)), ("nt_rev", "f8", 128),
]
# coefficients (Coefficients fields this module owns): a line this many times the median bin (0 = off); the
# highest rate it acts at, Hz
COEF_FIELDS = [("notch_ratio", "f8"), ("notch_max_rate", "f8"), ("notch_max_att", "f8")]  # …, the largest
#   attitude oscillation A/(2πf) a line may have to be vibration, rad (0 = no such test)

NOTCH_N = 128  # ring of raw rates per axis (5 s at 25 Hz)
NOTCH_BITS = 7  # log2(NOTCH_N): the FFT's stages
NOTCH_HOP = 64  # samples between evaluations (two per ring)
NOTCH_FMIN_HZ = 2.0  # below this a line is motion (a multirotor's attitude loop, a pendulum)
NOTCH_Q = 2.0


@njit
def notch_push(st, co, gx, gy, gz):
    """Record a raw rate; every NOTCH_HOP samples look for lines.  Returns the notched (gx, gy, gz)."""
    k = int(st.nt_head)
    st.nt_ring[k, 0], st.nt_ring[k, 1], st.nt_ring[k, 2] = gx, gy, gz
    st.nt_head = float((k + 1) % NOTCH_N)
    st.nt_count = min(st.nt_count + 1.0, float(NOTCH_N))
    st.nt_since += 1.0
    dt = st.dt_nom
    if st.nt_count >= NOTCH_N and st.nt_since >= NOTCH_HOP and dt > 0.0 and 1.0 / dt <= co.notch_max_rate:
        st.nt_since = 0.0
        fs = 1.0 / dt
        kmin = max(int(math.ceil(NOTCH_FMIN_HZ * NOTCH_N / fs)), 1)
        nb = int(0.45 * NOTCH_N) - kmin + 1
        if nb >= 8:
            _spectra(st)
            for axis in range(3):
                _detect(st, co, axis, fs, kmin, nb)
    return _apply(st, 0, gx), _apply(st, 1, gy), _apply(st, 2, gz)


@njit
def _window(st, axis, out):
    """The ring's axis oldest first, demeaned and Hann-windowed, into ``out`` in bit-reversed order (the FFT's)."""
    head = int(st.nt_head)
    mean = 0.0
    for i in range(NOTCH_N):
        mean += st.nt_ring[i, axis]
    mean /= NOTCH_N
    for i in range(NOTCH_N):
        out[int(st.nt_rev[i])] = (st.nt_ring[(head + i) % NOTCH_N, axis] - mean) * st.nt_win[i]


@njit
def _fft(re, im, tw):
    """In-place radix-2 FFT of NOTCH_N points (input in bit-reversed order); tw[k] = e^(−2πik/N) as (cos, −sin)."""
    half = 1
    while half < NOTCH_N:
        step = NOTCH_N // (2 * half)
        for start in range(0, NOTCH_N, 2 * half):
            for j in range(half):
                wr = tw[j * step, 0]
                wi = tw[j * step, 1]
                a = start + j
                b = a + half
                tr = wr * re[b] - wi * im[b]
                ti = wr * im[b] + wi * re[b]
                re[b] = re[a] - tr
                im[b] = im[a] - ti
                re[a] += tr
                im[a] += ti
        half *= 2


@njit
def _spectra(st):
    """|X_k|² of the three windowed axes for k < NOTCH_N/2 into nt_pow[axis] (the DFT power a Goertzel filter at
    bin k gives): axes x and y in one complex FFT (z = x + i y, X_k = (Z_k + Z*_{N−k})/2, Y_k = (Z_k − Z*_{N−k})/2i),
    z in a second.  Two 128-point FFTs instead of 55 Goertzel passes per axis: a tenth of the work."""
    re, im, tw, pw = st.nt_x, st.nt_y, st.nt_tw, st.nt_pow
    _window(st, 0, re)
    _window(st, 1, im)
    _fft(re, im, tw)
    for k in range(1, NOTCH_N // 2):
        ar, ai = re[k], im[k]
        br, bi = re[NOTCH_N - k], -im[NOTCH_N - k]  # Z*_{N−k}
        pw[0, k] = 0.25 * ((ar + br) ** 2 + (ai + bi) ** 2)
        pw[1, k] = 0.25 * ((ar - br) ** 2 + (ai - bi) ** 2)
    _window(st, 2, re)
    for i in range(NOTCH_N):
        im[i] = 0.0
    _fft(re, im, tw)
    for k in range(1, NOTCH_N // 2):
        pw[2, k] = re[k] * re[k] + im[k] * im[k]


@njit
def _detect(st, co, axis, fs, kmin, nb):
    """The strongest bin in kmin .. kmin+nb−1 against the median bin on one axis; set or release its notch."""
    pw = st.nt_med  # scratch: the bins' power, partitioned for the median
    best = 0.0
    kbest = kmin
    for kk in range(nb):
        p = st.nt_pow[axis, kmin + kk]
        pw[kk] = p
        if p > best:
            best = p
            kbest = kmin + kk
    med = _kth(pw, nb, nb // 2)  # the median bin
    if not med > 0.0:
        return
    ratio = best / med
    f0 = kbest * fs / NOTCH_N
    # the line's rate amplitude from its bin (a Hann-windowed sine of amplitude A: |X_k| = A N / 4) and the attitude
    # oscillation it integrates to, A/(2πf): vibration is a fraction of a degree, a hand's or a vehicle's own
    # oscillating rotation tens of degrees
    att = 4.0 * math.sqrt(best) / NOTCH_N / (2.0 * math.pi * f0)
    if ratio > co.notch_ratio and (co.notch_max_att <= 0.0 or att <= co.notch_max_att):
        if st.nt_f[axis] != f0:
            _design(st, axis, f0, fs)
    elif (ratio < 0.25 * co.notch_ratio or (co.notch_max_att > 0.0 and att > 2.0 * co.notch_max_att)) \
            and st.nt_f[axis] > 0.0:
        st.nt_f[axis] = 0.0


@njit
def _kth(a, n, k):
    """The k-th smallest of a[0:n] (Hoare's selection, in place: a is scratch) — the value a sort would put at k."""
    lo, hi = 0, n - 1
    while lo < hi:
        pivot = a[(lo + hi) // 2]
        i, j = lo, hi
        while i <= j:
            while a[i] < pivot:
                i += 1
            while a[j] > pivot:
                j -= 1
            if i <= j:
                a[i], a[j] = a[j], a[i]
                i += 1
                j -= 1
        if k <= j:
            hi = j
        elif k >= i:
            lo = i
        else:
            break
    return a[k]


@njit
def _design(st, axis, f0, fs):
    """RBJ notch biquad at f0 (Hz), normalised a0 = 1; the filter's memory is kept."""
    w0 = 2.0 * math.pi * f0 / fs
    alpha = math.sin(w0) / (2.0 * NOTCH_Q)
    a0 = 1.0 + alpha
    c = st.nt_coef[axis]
    c[0] = 1.0 / a0  # b0
    c[1] = -2.0 * math.cos(w0) / a0  # b1
    c[2] = 1.0 / a0  # b2
    c[3] = -2.0 * math.cos(w0) / a0  # a1
    c[4] = (1.0 - alpha) / a0  # a2
    if st.nt_f[axis] == 0.0:  # a fresh notch starts from the current rate (no step)
        m = st.nt_mem[axis]
        x = st.nt_ring[(int(st.nt_head) - 1) % NOTCH_N, axis]
        m[0], m[1], m[2], m[3] = x, x, x, x
    st.nt_f[axis] = f0
    st.n_notch += 1.0


@njit
def _apply(st, axis, x):
    if st.nt_f[axis] <= 0.0:
        m = st.nt_mem[axis]
        m[0], m[1], m[2], m[3] = x, m[0], x, m[2]  # keep the memory current for a later notch
        return x
    c = st.nt_coef[axis]
    m = st.nt_mem[axis]  # x1, x2, y1, y2
    y = c[0] * x + c[1] * m[0] + c[2] * m[1] - c[3] * m[2] - c[4] * m[3]
    m[1] = m[0]
    m[0] = x
    m[3] = m[2]
    m[2] = y
    return y


@njit
def notch_reset(st):
    for i in range(NOTCH_N):
        st.nt_win[i] = 0.5 - 0.5 * math.cos(2.0 * math.pi * i / (NOTCH_N - 1))
        r = 0
        for b in range(NOTCH_BITS):
            r |= ((i >> b) & 1) << (NOTCH_BITS - 1 - b)
        st.nt_rev[i] = r
    for k in range(NOTCH_N // 2):
        st.nt_tw[k, 0] = math.cos(2.0 * math.pi * k / NOTCH_N)
        st.nt_tw[k, 1] = -math.sin(2.0 * math.pi * k / NOTCH_N)
    st.nt_head = 0.0
    st.nt_count = 0.0
    st.nt_since = 0.0
    for a in range(3):
        st.nt_f[a] = 0.0
