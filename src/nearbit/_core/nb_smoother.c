/*
 * nb_smoother.c: the offline method's per-row work (see nb_smoother.h); the reference is
 * nearbit.fusion.smoother (_offline_passes' pass loops, fuse_two_filters, _offline_rows).
 */
#include "nb_smoother.h"

/* np.degrees: x * (180 / pi) */
#define NB_SM_R2D (NB_R(180.0) / NB_PI)

static const char *const status_names[NB_SM_NSTATUS] = {
    "nan_reading", "saturated", "time_gap", "outlier", "no_estimate",
    "mag_disturbed", "no_heading", "near_vertical", "along_field", "mag_dead_axis"};

const char *nb_smoother_status_name(int bit) { return (bit >= 0 && bit < NB_SM_NSTATUS) ? status_names[bit] : ""; }

/* ------------------------------------------------------------------ a filter pass */
void nb_smoother_pass_init(nb_smoother_pass *st, const nb_m2_settings *m2, const nb_kf1_settings *kf1,
                           const nb_real field_ned_ut[3], nb_real gravity) {
    nb_m2_init(&st->m2, m2);
    nb_kf1_init(&st->kf1, kf1, field_ned_ut, gravity);
}

int nb_smoother_pass_step(nb_smoother_pass *st, nb_stamp t, const nb_real acc_c[3], const nb_real mag_c[3],
                          const nb_real gyr[3], int gap, int reopen, nb_real q[4], nb_real P[9]) {
    nb_real acc_a[3], w_m2[3];
    int i, j, have;
    /* assist_and_attitude: dt = t - t_prev (0 while there is none), t_prev carried; M2 by the
     * rate less KF1's gyro bias so far */
    const nb_time tt = nb_time_of(t);
    const nb_real dt = nb_time_set(st->m2.t_last) ? nb_tdiff(tt, st->m2.t_last) : NB_R(0.0);
    st->m2.t_last = tt;
    nb_kf1_unbiased_rate(&st->kf1, gyr, w_m2);
    nb_m2_step(&st->m2, acc_c, mag_c, w_m2, dt, acc_a);
    /* AttitudeEKF.batch: reopen before the row's update; mag_trusted not given (trusted) */
    if (reopen) nb_kf1_reopen(&st->kf1);
    have = nb_kf1_update(&st->kf1, tt, gyr, acc_a, mag_c, acc_c, gap, 1);
    if (have) {
        /* the filter's attitude covariance: the passes fuse by it */
        nb_kf1_get_q(&st->kf1, q);
        for (i = 0; i < 3; ++i)
            for (j = 0; j < 3; ++j) P[3 * i + j] = st->kf1.P[i][j];
    } else {
        for (i = 0; i < 4; ++i) q[i] = NB_NAN;
        for (i = 0; i < 9; ++i) P[i] = NB_NAN;
    }
    return have;
}

/* ------------------------------------------------------------------ the fused row */
static int all_finite(const nb_real *x, int n) {
    int i;
    for (i = 0; i < n; ++i)
        if (!nb_isfinite(x[i])) return 0;
    return 1;
}

/* rotations.quat_normalize: q / |q|, the sign flipped where the scalar part is negative */
static void quat_normalize(const nb_real q[4], nb_real out[4]) {
    const nb_real n = nb_sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
    int i;
    for (i = 0; i < 4; ++i) out[i] = q[i] / n;
    if (out[0] < NB_R(0.0))
        for (i = 0; i < 4; ++i) out[i] = -out[i];
}

/* rotations.rotvec_from_quat: the logarithm, angle in [0, pi] */
static void rotvec_from_quat(const nb_real q[4], nb_real rv[3]) {
    nb_real u[4], s, angle, k;
    quat_normalize(q, u);
    s = nb_sqrt(u[1] * u[1] + u[2] * u[2] + u[3] * u[3]);
    angle = NB_R(2.0) * nb_atan2(s, u[0]);
    k = s < NB_R(1e-12) ? NB_R(2.0) : angle / s;
    rv[0] = k * u[1];
    rv[1] = k * u[2];
    rv[2] = k * u[3];
}

/* numpy.linalg.solve(a, b) for 3x3 a and b (row-major): LU with partial pivoting (LAPACK's
 * getrf/getrs), then forward and back substitution. A singular a gives inf/NaN, as the
 * reference would raise; the covariances fused here are positive definite. */
static void solve3(const nb_real a_in[9], const nb_real b_in[9], nb_real x[9]) {
    nb_real a[9], b[9], t;
    int i, j, k, p;
    for (i = 0; i < 9; ++i) {
        a[i] = a_in[i];
        b[i] = b_in[i];
    }
    for (k = 0; k < 3; ++k) {
        p = k;
        for (i = k + 1; i < 3; ++i)
            if (nb_fabs(a[3 * i + k]) > nb_fabs(a[3 * p + k])) p = i;
        if (p != k)
            for (j = 0; j < 3; ++j) {
                t = a[3 * k + j];
                a[3 * k + j] = a[3 * p + j];
                a[3 * p + j] = t;
                t = b[3 * k + j];
                b[3 * k + j] = b[3 * p + j];
                b[3 * p + j] = t;
            }
        for (i = k + 1; i < 3; ++i) {
            const nb_real l = a[3 * i + k] / a[3 * k + k];
            a[3 * i + k] = l;
            for (j = k + 1; j < 3; ++j) a[3 * i + j] -= l * a[3 * k + j];
            for (j = 0; j < 3; ++j) b[3 * i + j] -= l * b[3 * k + j];
        }
    }
    for (j = 0; j < 3; ++j)
        for (i = 2; i >= 0; --i) {
            nb_real s = b[3 * i + j];
            for (k = i + 1; k < 3; ++k) s -= a[3 * i + k] * x[3 * k + j];
            x[3 * i + j] = s / a[3 * i + i];
        }
}

int nb_smoother_fuse(const nb_real q_f[4], const nb_real P_f[9], const nb_real q_b[4], const nb_real P_b[9],
                     nb_real q[4], nb_real P[9]) {
    const int have_f = all_finite(q_f, 4) && all_finite(P_f, 9);
    const int have_b = all_finite(q_b, 4) && all_finite(P_b, 9);
    nb_real qc[4], dq[4], delta[3], s[9], pft[9], x[9], gain[9], ds[3], e[4], qs[4], ps[9];
    int i, j;
    if (!have_f || !have_b) {
        const nb_real *qq = have_f ? q_f : q_b, *pp = have_f ? P_f : P_b;
        for (i = 0; i < 4; ++i) q[i] = (have_f || have_b) ? qq[i] : NB_NAN;
        for (i = 0; i < 9; ++i) P[i] = (have_f || have_b) ? pp[i] : NB_NAN;
        return have_f ? 1 : (have_b ? 2 : 0);
    }
    /* delta = Log(q_f^-1 (x) q_b) */
    qc[0] = q_f[0];
    qc[1] = -q_f[1];
    qc[2] = -q_f[2];
    qc[3] = -q_f[3];
    nb_quat_multiply(qc, q_b, dq);
    rotvec_from_quat(dq, delta);
    /* gain = solve(P_f + P_b, P_f^T)^T = P_f (P_f + P_b)^-1 */
    for (i = 0; i < 9; ++i) s[i] = P_f[i] + P_b[i];
    for (i = 0; i < 3; ++i)
        for (j = 0; j < 3; ++j) pft[3 * i + j] = P_f[3 * j + i];
    solve3(s, pft, x);
    for (i = 0; i < 3; ++i)
        for (j = 0; j < 3; ++j) gain[3 * i + j] = x[3 * j + i];
    for (i = 0; i < 3; ++i) ds[i] = gain[3 * i] * delta[0] + gain[3 * i + 1] * delta[1] + gain[3 * i + 2] * delta[2];
    nb_quat_from_rotvec(ds, e);
    nb_quat_multiply(q_f, e, qs);
    quat_normalize(qs, q);
    /* P_s = P_f - gain P_f, symmetrised */
    for (i = 0; i < 3; ++i)
        for (j = 0; j < 3; ++j)
            ps[3 * i + j] = P_f[3 * i + j] - (gain[3 * i] * P_f[j] + gain[3 * i + 1] * P_f[3 + j] +
                                              gain[3 * i + 2] * P_f[6 + j]);
    for (i = 0; i < 3; ++i)
        for (j = 0; j < 3; ++j) P[3 * i + j] = NB_R(0.5) * (ps[3 * i + j] + ps[3 * j + i]);
    return 3;
}

void nb_smoother_init(nb_smoother_state *st, const nb_smoother_settings *settings) {
    static const nb_smoother_settings defaults = NB_SMOOTHER_SETTINGS_DEFAULT;
    const nb_smoother_settings *s = settings ? settings : &defaults;
    int i;
    for (i = 0; i < 3; ++i) st->m_n[i] = (nb_real)s->field_ned_ut[i];
    st->tilt_floor = (nb_real)(s->accel_bias_ms2 / s->gravity);
    st->heading_floor = (nb_real)(s->mag_misalignment_deg * (3.14159265358979323846 / 180.0));
    st->declination = (nb_real)(s->declination_deg * (3.14159265358979323846 / 180.0));
    nb_toolface_init(&st->tf, &s->toolface, (nb_real)s->dip_deg);
}

uint32_t nb_smoother_row(const nb_smoother_state *st, const nb_real q_f[4], const nb_real P_f[9], int status_f,
                         const nb_real q_b[4], const nb_real P_b[9], int status_b, uint32_t flags, int dead,
                         nb_real out[8], nb_real q_out[4], nb_real P_out[9]) {
    nb_real q[4], P[9], a[4], sig[4];
    uint32_t status;
    int i, have, heading, no_heading, vertical, along, disturbed;
    nb_smoother_fuse(q_f, P_f, q_b, P_b, q, P);
    nb_attitude_angles(q, st->m_n, a);
    nb_angle_sigmas(q, P, st->m_n, NB_ANGLE_SIGMAS_EPS, st->tilt_floor, st->heading_floor, sig);
    vertical = nb_near_vertical(a[0], sig[0], st->tf.vertical_inc);
    along = nb_along_field(a[0], a[1] - st->declination, st->tf.dip, st->tf.cos_along);
    have = all_finite(q, 4);
    /* a heading exists where either pass has one */
    heading = (all_finite(q_f, 4) && status_f != NB_KF1_NO_HEADING) ||
              (all_finite(q_b, 4) && status_b != NB_KF1_NO_HEADING);
    no_heading = have && !heading;
    if (no_heading) along = 0;
    disturbed = status_f == NB_KF1_MAG_DISTURBED || status_b == NB_KF1_MAG_DISTURBED;
    status = flags & (NB_SM_ST_NAN_READING | NB_SM_ST_SATURATED | NB_SM_ST_TIME_GAP | NB_SM_ST_OUTLIER);
    if (!have) status |= NB_SM_ST_NO_ESTIMATE;
    if (have && disturbed) status |= NB_SM_ST_MAG_DISTURBED;
    if (no_heading) status |= NB_SM_ST_NO_HEADING;
    if (have && vertical) status |= NB_SM_ST_NEAR_VERTICAL;
    if (have && along) status |= NB_SM_ST_ALONG_FIELD;
    if (dead) status |= NB_SM_ST_MAG_DEAD_AXIS;
    out[0] = a[0] * NB_SM_R2D;
    out[1] = (vertical || no_heading) ? NB_NAN : a[1] * NB_SM_R2D;
    out[2] = vertical ? NB_NAN : a[2] * NB_SM_R2D;
    out[3] = (along || no_heading) ? NB_NAN : a[3] * NB_SM_R2D;
    for (i = 0; i < 4; ++i) out[4 + i] = sig[i] * NB_SM_R2D;
    if (q_out)
        for (i = 0; i < 4; ++i) q_out[i] = q[i];
    if (P_out)
        for (i = 0; i < 9; ++i) P_out[i] = P[i];
    return status;
}
