"""The memory layouts the closed-loop kernels share (numba_peer.py, closed_loop.h): one definition.

* P: the per-sample constants of the closed loop, one row per sample (the NumPy twin's ``p_*``, ``c_*``, ``f_*``);
* G: the run's constants; T: the per-step times; M: the metrics, one row per sample; A: what the right-hand side
  leaves for the metrics.

The C++ reads them from the header :func:`afsmc_jax.native.build.constants_header` makes of this module.
"""

from afsmc_jax.core.params import N_DOF, N_RULES
from afsmc_jax.core.solution import STATUS_BOUND, STATUS_NONFINITE

N_STATE = 2 * N_DOF + N_DOF * N_RULES  # z, zdot, theta_k

__all__ = ["N_DOF", "N_RULES", "N_STATE", "STATUS_BOUND", "STATUS_NONFINITE"]

# ---- one row of P per sample: scalars, then blocks of 4 (modal), 6 (per axis) and 30 (per axis and rule, 5 i + m)
(
    S00A, S00B, S01, D0, D1, S11,  # Schur complement of the plant's D (S00 = s00a - s00b c^2, det = d0 - d1 c^2)
    HM00, HM01, HM02, HM12, HM13,  # -H M^-1 (HM02 times cos phi)
    H00, H01, H12, H13, PKC, PH, PGB0, PGB1, L1, L2,  # plant H, kc, h, gravity, link lengths
    CGD0, CGD1, CKC, CH, CH00, CH01, CH12, CH13,  # controller's a_D D
    CK20, CK21, CH20, CH21, CGB0, CGB1,  # controller's a_C C and a_B gravity
) = range(35)  # fmt: skip
MINV, PKQ, PCD, CM, CKQ = 35, 39, 43, 47, 51
LAM, AG, GAM, LO, HI, IW6 = 55, 61, 67, 73, 79, 85
CEN, IWID, CIW = 91, 121, 151
N_P = 181

# ---- run constants G and per-step times TT (columns), both in the run's dtype
G_TH1D, G_RATE, G_HDT, G_DT, G_SIXTH, G_TRANS, G_QMAX, G_RMAX, G_FLOOR, G_ONE, G_ZERO, G_REACH = range(12)
G_HB0, G_HB1, G_HB2, G_HA1, G_HA2, G_CTH, G_STH = range(12, 19)
N_G = 19
T_T, T_HALF, T_END, T_ZD1, T_ZD1H, T_ZD1E, T_COS, T_SIN = range(8)

# ---- metrics M, one row per sample: (key, offset, shape per sample)
METRICS = (
    ("n", 0, ()),
    ("sum_e2", 1, (6,)),
    ("max_e", 7, (6,)),
    ("sum_pe2", 13, (2,)),
    ("max_pe", 15, (2,)),
    ("max_pe_norm", 17, ()),
    ("sum_u2", 18, (6,)),
    ("max_u", 24, (6,)),
    ("tv_u", 30, (6,)),
    ("u_prev", 36, (6,)),
    ("max_q", 42, (4,)),
    ("sum_q2", 46, (4,)),
    ("hp", 50, (4, 6)),  # [u, u(n-1), y, y(n-1)] of the high-pass, per axis
    ("sum_hp2", 74, (6,)),
    ("t_reach", 80, (6,)),
)
M_N, M_SE2, M_ME, M_SPE2, M_MPE, M_MPEN, M_SU2, M_MU, M_TV, M_UP, M_MQ, M_SQ2, M_HP, M_SHP2, M_TR = (
    o for _, o, _ in METRICS
)
N_M = 86
METRIC_KEYS = tuple(k for k, _, _ in METRICS)

# ---- what the right-hand side leaves for the metrics (stage 1): e, u, s, cos(z[:2])
A_E, A_U, A_S, A_CZ = 0, 6, 12, 18
N_AUX = 20
