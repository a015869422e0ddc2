"""Index layout of the kernel's flat arrays.

The hot path works on plain float64 arrays so that numba can compile it: ``coef`` holds the derived coefficients
(built once from ``Params`` by ``mav_ahrs.params.derive_coefficients``), ``s`` the scalar part of the filter state,
``info`` one output row per IMU sample in the batch call.  Names are the only place these numbers appear.
"""

# ---- strategies (paper Tables 3/4) ----
STRAT_LIWANG2013 = 0  # AKF_III, the paper's filter
STRAT_WANG2004 = 1  # AKF_I
STRAT_MUNGUIA2011 = 2  # AKF_II
STRAT_FIXED = 3  # no adaptation
STRATEGIES = {"liwang2013": STRAT_LIWANG2013, "wang2004": STRAT_WANG2004, "munguia2011": STRAT_MUNGUIA2011,
              "fixed": STRAT_FIXED}

# ---- adaptive modes (§3.3.2) ----
MODE_ALIGN = -1  # initial alignment, no filter yet
MODE_NON_ACC = 0
MODE_LOW_ACC = 1
MODE_HIGH_ACC = 2
MODE_NAMES = {MODE_ALIGN: "align", MODE_NON_ACC: "non-acc", MODE_LOW_ACC: "low-acc", MODE_HIGH_ACC: "high-acc"}

# ---- status codes returned by process_imu ----
ST_OK = 0
ST_ALIGNING = 1
ST_ALIGNED = 2
ST_GAP = 3  # accepted, but the time step was too long to integrate: attitude held, covariance grown
ST_SKIP_NONFINITE = -1
ST_SKIP_SATURATED = -2
ST_SKIP_TIME = -3

# ---- coefficients ----
C_G = 0  # gravity, m/s²
C_STRATEGY = 1
C_ARW2 = 2  # gyro angle random walk², rad²/s   (Q_a, eq. 22)
C_RRW2 = 3  # gyro rate random walk², rad²/s³   (Q_b, eq. 22)
C_SFS2 = 4  # scale-factor stability², 1/s      (Q_s, eq. 22)
C_SA2 = 5  # 5,6,7: accelerometer variance per body axis, (m/s²)² (eq. 24)
C_SPSI2 = 8  # compass heading variance, rad²   (eq. 23)
C_K = 9  # additive-noise scale k (eq. 26)
C_THACC = 10  # Th_acc, m/s² (eq. 26/27)
C_THL = 11  # Th_L (eq. 27)
C_DECL = 12  # magnetic declination, rad (east positive)
C_WIE = 13  # 13,14,15: earth rate in NED, rad/s (zero when disabled)
C_ALIGN_WIN = 16  # alignment window, s
C_ALIGN_BIAS = 17  # 1: initial gyro bias = mean gyro over the window when still
C_ALIGN_GYR_STD = 18  # stillness test: max gyro std, rad/s
C_ALIGN_ACC_STD = 19  # stillness test: max accelerometer std, m/s²
C_P0_TILT2 = 20  # initial covariances
C_P0_HEAD2 = 21
C_P0_BIAS2 = 22
C_P0_SCALE2 = 23
C_GYR_RANGE = 24  # rad/s: |gyro| at or above is saturated
C_ACC_RANGE = 25  # m/s²
C_MAG_MIN = 26  # gauss: accepted magnetometer norm range
C_MAG_MAX = 27
C_MAX_DT = 28  # s: longer IMU steps are gaps
C_ALPHA0 = 29  # non-acceleration threshold sqrt(σx²+σy²+σz²), m/s² (§3.3.2)
C_HEAD_MIN_HORIZ = 30  # minimum horizontal field fraction for a heading update (|H_h|/|H|)
C_ACC_GATE = 31  # innovation gate on accelerometer rows (sigma, 0 = off)
C_HEAD_GATE = 32  # innovation gate on the heading row (sigma, 0 = off)
C_HEAD_TILT = 33  # tilt used for the compass heading: 0 accelerometer (eq. 2, the paper), 1 the filter's attitude
C_ALPHA_MODE = 34  # dynamic scalar: 0 | |f| - g | (eq. 25), 1 |C f - (0, 0, -g)| (specific-force residual)
C_REST_BIAS = 35  # 1: zero-rate updates of the gyro bias while at rest
C_REST_GYR = 36  # rest test: |ω - Ĝ_b| below this, rad/s
C_REST_ACC = 37  # rest test: | |f| - g | below this, m/s²
C_REST_TIME = 38  # rest after this long, s
C_REST_R = 39  # zero-rate measurement variance, (rad/s)²
C_MAG_REJECT = 40  # 1: skip the heading row while the field's norm or dip is off its reference
C_MAG_NORM_THR = 41  # relative norm deviation
C_MAG_DIP_THR = 42  # dip deviation, rad
C_MAG_NEW_FIELD = 43  # a steady disturbed field is accepted as the new reference after this long, s
C_ACC_LP = 44  # option: time constant of a low-pass of C f^b in the navigation frame for the δf rows, s (0 = off)
C_GNSS = 45  # option gnss_accel: 1 = the δf rows compare C f^b with the GNSS-velocity acceleration minus g
C_GNSS_LAG = 46  # latency of the GNSS velocity behind the IMU clock, s
C_GNSS_R = 47  # variance of one GNSS-compensated δf row, (m/s²)²
C_GNSS_TIMEOUT = 48  # aided while the last GNSS update is younger than this, s
C_GNSS_GATE = 49  # innovation gate on the GNSS-compensated rows, σ (0 = off)
C_GNSS_MAX_DT = 50  # GNSS velocity pairs further apart than this are not differenced, s
N_COEF = 56

# ---- scalar state ----
S_ALIGNED = 0
S_HAVE_T = 1
# index 2 is free
S_ALPHA = 3
S_MODE = 4
S_HEAD_RES = 5  # last heading residual δψ, rad (eq. 18)
S_MAG_PENDING = 6  # a magnetometer sample waits for the next IMU epoch
S_MAG = 7  # 7,8,9: that sample, gauss
S_W = 10  # 10,11,12: last corrected body rate, rad/s
S_N_IMU = 13  # counters
S_N_MAG = 14
S_SKIP_NONFINITE = 15
S_SKIP_SATURATED = 16
S_SKIP_TIME = 17
S_SKIP_MAG = 18
S_IMU_GAPS = 19
S_N_HEAD_UPD = 20
S_AL_N = 21  # alignment accumulators
S_AL_T0 = 22
S_AL_ACC = 23  # 23..25 sum of f^b
S_AL_MAG = 26  # 26..28 sum of H^b
S_AL_NMAG = 29
S_AL_GYR = 30  # 30..32 sum of ω
S_AL_GYR2 = 33  # 33..35 sum of ω²
S_AL_ACC2 = 36  # 36..38 sum of f²
S_R = 39  # 39..41 R diagonal used at the last epoch
S_T_LAST = 42  # time of the last accepted IMU sample, s
S_N_GATED = 43
S_REST_T0 = 44  # start of the current still period (NaN: moving)
S_REST = 45  # 1 while at rest
S_N_REST_UPD = 46
S_MAG_REF_NORM = 47  # reference field norm (0: not set yet)
S_MAG_REF_DIP = 48  # reference dip, rad
S_MAG_DIST = 49  # 1 while the field is disturbed
S_MAG_DIST_T0 = 50
S_N_MAG_REJ = 51
S_ALP = 52  # 52..54 low-passed specific force in n_c (option acc_lowpass_s), m/s²
S_ALP_SET = 55
S_DT_LAST = 56  # the last IMU step, s
# option gnss_accel: the running integral of C_b^{nc} f^b (a velocity, m/s, in n_c) and its history, so that a
# GNSS velocity pair [v0 @ τ0, v1 @ τ1] (τ = arrival time − latency) is compared with ∫_{τ0}^{τ1} C f dt over the
# very same interval
S_VCUM = 57  # 57..59 ∫ C_b^{nc} f^b dt, m/s
S_RING_HEAD = 60  # next ring slot to write
S_RING_COUNT = 61  # filled ring slots
S_RING_T_LAST = 62  # time of the newest ring entry, s
S_N_GNSS = 63  # accepted GNSS velocity samples
S_GNSS_PEND = 64  # a GNSS velocity waits for the IMU clock to pass its time of validity
S_GNSS_T = 65  # its time of validity (arrival − latency), s
S_GNSS_V = 66  # 66..68 its velocity NED, m/s
S_GNSS_HAVE_PREV = 69
S_GNSS_T_PREV = 70
S_GNSS_V_PREV = 71  # 71..73
S_GNSS_T_USED = 74  # IMU time of the last GNSS-compensated update, s
S_N_GNSS_UPD = 75
# 76, 77 free
S_SKIP_GNSS = 78  # GNSS samples rejected (non-finite, out of order)
# 79..81 free
S_TMP0 = 82  # 82..84, 85..87: scratch for gnss_update
S_TMP1 = 85
N_SCALAR = 96
RING_N = 512  # ring entries (t, ∫C f dt N, E, D), one at most every RING_DT_S
RING_DT_S = 0.01
S_RING = N_SCALAR  # S_RING + 4 * slot + (0 t | 1..3 v)
N_STATE = N_SCALAR + 4 * RING_N

# ---- batch output columns ----
I_STATUS = 0
I_MODE = 1
I_ALPHA = 2
I_GB = 3  # 3..5 gyro bias estimate, rad/s
I_PDIAG = 6  # 6..14 diag(P)
N_INFO = 15
