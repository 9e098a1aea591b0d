/*
 * nb_kf1.c: KF1, the quaternion attitude EKF, in plain C99 (see nb_kf1.h).
 *
 * Each function below mirrors the method of nearbit.fusion.kf1.AttitudeEKF named in its
 * comment, in the same order of operations, so the two agree to rounding. Matrix products
 * are written out dense (no structure exploited) so that NaN and Inf travel as in numpy.
 * Python's max(a, b)/min(a, b) (first argument unless the second is strictly larger/smaller)
 * and numpy's np.maximum/np.minimum (NaN-propagating) are kept apart on purpose.
 */
#include "nb_kf1.h"

#include <math.h>
#include <stddef.h>

#define NX NB_KF1_NX
/* pi/180, rounded once from the double quotient (the double build's value as before) */
#define NB_DEG ((nb_real)(3.141592653589793238462643383279502884 / 180.0))
#ifdef NB_SINGLE
#define nb_copysign copysignf
#else
#define nb_copysign copysign
#endif
#define NB_TNAN NB_TIME_NONE /* a time that is not set */
/* kf1._ALIGN_SIGMA_MIN_DEG: the alignment's attitude 1 sigma is at least this (deg) */
#define NB_ALIGN_SIGMA_MIN_DEG NB_R(2.0)

/* a time is set (nb_real.h: not NaN in the double build, not NB_TIME_NONE in the single) */
#define time_set(t) nb_time_set(t)

/* the difference of two absolute times, formed in nb_time (double, or int64 ticks: exact) and
 * only then nb_real (NaN if t0 is not set) */
static nb_real since(nb_time t, nb_time t0) { return nb_tdiff(t, t0); }

/* a counter (int64) as nb_real: through int32 in the single build (a count of rows in one
 * alignment window, far below 2^31), so that no int64 -> float conversion is linked */
#ifdef NB_SINGLE
#define NB_COUNT(n) ((nb_real)(int32_t)(n))
#define NB_ASUM0 NB_R(0.0)
/* the mean of an alignment sum: the pivot plus the mean deviation */
#define ALIGN_MEAN(sum, piv, n) ((piv) + (sum) / NB_COUNT(n))
#else
#define NB_COUNT(n) ((nb_real)(n))
#define NB_ASUM0 0.0
#define ALIGN_MEAN(sum, piv, n) ((nb_real)((sum) / (double)(n)))
#endif

/* ------------------------------------------------------------------ scalar helpers */
/* a . b, summed left to right */
static nb_real dot3(const nb_real a[3], const nb_real b[3]) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

static nb_real py_max(nb_real a, nb_real b) { return (b > a) ? b : a; }
static nb_real py_min(nb_real a, nb_real b) { return (b < a) ? b : a; }
static nb_real np_maximum(nb_real a, nb_real b) {
    if (isnan(a)) return a;
    if (isnan(b)) return b;
    return (a >= b) ? a : b;
}
static nb_real np_minimum(nb_real a, nb_real b) {
    if (isnan(a)) return a;
    if (isnan(b)) return b;
    return (a <= b) ? a : b;
}
static int finite3(const nb_real v[3]) { return isfinite(v[0]) && isfinite(v[1]) && isfinite(v[2]); }

/* out = init (NULL: 0) + sum_t coef[t] rows[t], over NX-vectors, the terms in order (out may
 * be init; the rows are read before out is written) */
#if defined(__SSE2__) || defined(__ARM_NEON)
/* with vector units (x86-64, AArch64) the loop over an array vectorises (the same operations
 * per element, so the same results: about 1.5 % of the chain's time on x86-64) */
static void lincomb(nb_real out[NX], const nb_real *init, int n, const nb_real *coef, const nb_real *const *rows) {
    nb_real y[NX];
    int t, k;
    if (init) {
        for (k = 0; k < NX; ++k) y[k] = init[k];
    } else {
        for (k = 0; k < NX; ++k) y[k] = NB_R(0.0);
    }
    for (t = 0; t < n; ++t) {
        const nb_real a = coef[t], *r = rows[t];
        for (k = 0; k < NX; ++k) y[k] += a * r[k];
    }
    for (k = 0; k < NX; ++k) out[k] = y[k];
}
#else
/* scalar FPUs (the Cortex-M4F): eight named accumulators stay in registers */
static void lincomb(nb_real out[NX], const nb_real *init, int n, const nb_real *coef, const nb_real *const *rows) {
    nb_real y0, y1, y2, y3, y4, y5, y6, y7;
    int t;
    if (init) {
        y0 = init[0]; y1 = init[1]; y2 = init[2]; y3 = init[3];
        y4 = init[4]; y5 = init[5]; y6 = init[6]; y7 = init[7];
    } else {
        y0 = y1 = y2 = y3 = y4 = y5 = y6 = y7 = NB_R(0.0);
    }
    for (t = 0; t < n; ++t) {
        const nb_real a = coef[t], *r = rows[t];
        y0 += a * r[0]; y1 += a * r[1]; y2 += a * r[2]; y3 += a * r[3];
        y4 += a * r[4]; y5 += a * r[5]; y6 += a * r[6]; y7 += a * r[7];
    }
    out[0] = y0; out[1] = y1; out[2] = y2; out[3] = y3;
    out[4] = y4; out[5] = y5; out[6] = y6; out[7] = y7;
}
#endif

/* ------------------------------------------------------------------ quaternions */
/* _qmul: Hamilton product r = p (x) q (r may not alias p or q) */
static void qmul(const nb_real p[4], const nb_real q[4], nb_real r[4]) {
    r[0] = p[0] * q[0] - p[1] * q[1] - p[2] * q[2] - p[3] * q[3];
    r[1] = p[0] * q[1] + p[1] * q[0] + p[2] * q[3] - p[3] * q[2];
    r[2] = p[0] * q[2] - p[1] * q[3] + p[2] * q[0] + p[3] * q[1];
    r[3] = p[0] * q[3] + p[1] * q[2] - p[2] * q[1] + p[3] * q[0];
}

/* _qnorm: unit quaternion with q0 >= 0, into out */
static void qnorm(const nb_real q[4], nb_real out[4]) {
    nb_real n = nb_sqrt(dot3(q, q) + q[3] * q[3]);
    int i;
    if (q[0] >= NB_R(0.0)) {
        for (i = 0; i < 4; ++i) out[i] = q[i] / n;
    } else {
        for (i = 0; i < 4; ++i) out[i] = -q[i] / n;
    }
}

/* _dcm: C_bn(q), eq. (1) */
static void dcm(const nb_real q[4], nb_real c[3][3]) {
    nb_real q0 = q[0], q1 = q[1], q2 = q[2], q3 = q[3];
    c[0][0] = q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3;
    c[0][1] = NB_R(2.0) * (q1 * q2 - q0 * q3);
    c[0][2] = NB_R(2.0) * (q1 * q3 + q0 * q2);
    c[1][0] = NB_R(2.0) * (q1 * q2 + q0 * q3);
    c[1][1] = q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3;
    c[1][2] = NB_R(2.0) * (q2 * q3 - q0 * q1);
    c[2][0] = NB_R(2.0) * (q1 * q3 - q0 * q2);
    c[2][1] = NB_R(2.0) * (q2 * q3 + q0 * q1);
    c[2][2] = q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3;
}

/* _exp_quat: Exp of a rotation vector */
static void exp_quat(nb_real vx, nb_real vy, nb_real vz, nb_real e[4]) {
    nb_real a = nb_sqrt(vx * vx + vy * vy + vz * vz);
    nb_real s;
    if (a < NB_R(1e-8)) {
        e[0] = NB_R(1.0) - a * a / NB_R(8.0);
        e[1] = NB_R(0.5) * vx;
        e[2] = NB_R(0.5) * vy;
        e[3] = NB_R(0.5) * vz;
        return;
    }
    s = nb_sin(NB_R(0.5) * a) / a;
    e[0] = nb_cos(NB_R(0.5) * a);
    e[1] = s * vx;
    e[2] = s * vy;
    e[3] = s * vz;
}

/* q <- qnorm(q (x) Exp(v)) */
static void rotate_by(nb_real q[4], nb_real vx, nb_real vy, nb_real vz) {
    nb_real e[4], r[4];
    exp_quat(vx, vy, vz, e);
    qmul(q, e, r);
    qnorm(r, q);
}

/* _rot_from_vec: Exp([v x]) (Rodrigues) */
static void rot_from_vec(nb_real vx, nb_real vy, nb_real vz, nb_real r[3][3]) {
    nb_real a = nb_sqrt(vx * vx + vy * vy + vz * vz);
    nb_real k[3][3], kk[3][3], c1, c2;
    int i, j, l;
    k[0][0] = NB_R(0.0); k[0][1] = -vz; k[0][2] = vy;
    k[1][0] = vz; k[1][1] = NB_R(0.0); k[1][2] = -vx;
    k[2][0] = -vy; k[2][1] = vx; k[2][2] = NB_R(0.0);
    for (i = 0; i < 3; ++i)
        for (j = 0; j < 3; ++j) {
            nb_real acc = NB_R(0.0);
            for (l = 0; l < 3; ++l) acc += k[i][l] * k[l][j];
            kk[i][j] = acc;
        }
    if (a < NB_R(1e-8)) {
        for (i = 0; i < 3; ++i)
            for (j = 0; j < 3; ++j) r[i][j] = ((i == j) ? NB_R(1.0) : NB_R(0.0)) + k[i][j] + NB_R(0.5) * kk[i][j];
        return;
    }
    c1 = nb_sin(a) / a;
#ifdef NB_SINGLE
    {   /* 1 - cos a as 2 sin^2(a/2): in float 1 - cos a of a per-sample angle (1e-3 rad) keeps
         * one significant digit */
        nb_real h = nb_sin(NB_R(0.5) * a);
        c2 = NB_R(2.0) * (h * h) / (a * a);
    }
#else
    c2 = (NB_R(1.0) - nb_cos(a)) / (a * a);
#endif
    for (i = 0; i < 3; ++i)
        for (j = 0; j < 3; ++j) r[i][j] = ((i == j) ? NB_R(1.0) : NB_R(0.0)) + c1 * k[i][j] + c2 * kk[i][j];
}

static void skew_into(nb_real out[][NX], int row0, const nb_real v[3]) {
    out[row0 + 0][0] = NB_R(0.0);  out[row0 + 0][1] = -v[2]; out[row0 + 0][2] = v[1];
    out[row0 + 1][0] = v[2]; out[row0 + 1][1] = NB_R(0.0);   out[row0 + 1][2] = -v[0];
    out[row0 + 2][0] = -v[1]; out[row0 + 2][1] = v[0]; out[row0 + 2][2] = NB_R(0.0);
}

static nb_real norm3(const nb_real v[3]) { return nb_sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]); }

static void cross3(const nb_real a[3], const nb_real b[3], nb_real c[3]) {
    c[0] = a[1] * b[2] - a[2] * b[1];
    c[1] = a[2] * b[0] - a[0] * b[2];
    c[2] = a[0] * b[1] - a[1] * b[0];
}

/* triad's frame(a, b): columns t1, t2, t1 x t2 */
static void triad_frame(const nb_real a[3], const nb_real b[3], nb_real f[3][3]) {
    nb_real t1[3], t2[3], t3[3], na = norm3(a), n2;
    int i;
    for (i = 0; i < 3; ++i) t1[i] = a[i] / na;
    cross3(a, b, t2);
    n2 = norm3(t2);
    for (i = 0; i < 3; ++i) t2[i] /= n2;
    cross3(t1, t2, t3);
    for (i = 0; i < 3; ++i) {
        f[i][0] = t1[i];
        f[i][1] = t2[i];
        f[i][2] = t3[i];
    }
}

/* triad: C_bn from (field, gravity) in body and navigation frames, field exact */
static void triad(const nb_real fb[3], const nb_real gb[3], const nb_real fn[3], const nb_real gn[3],
                  nb_real c[3][3]) {
    nb_real an[3][3], ab[3][3];
    int i, j, k;
    triad_frame(fn, gn, an);
    triad_frame(fb, gb, ab);
    for (i = 0; i < 3; ++i)
        for (j = 0; j < 3; ++j) {
            nb_real acc = NB_R(0.0);
            for (k = 0; k < 3; ++k) acc += an[i][k] * ab[j][k];
            c[i][j] = acc;
        }
}

/* the next axis, cyclically */
static const unsigned char next3[3] = {1, 2, 0};

/* conventions.rotations.quat_from_dcm: Shepperd's method, then quat_normalize */
static void quat_from_dcm(nb_real c[3][3], nb_real q[4]) {
    nb_real tr = c[0][0] + c[1][1] + c[2][2];
    nb_real diag[4], s, n;
    int k = 0, i;
    diag[0] = tr;
    diag[1] = c[0][0];
    diag[2] = c[1][1];
    diag[3] = c[2][2];
    /* np.argmax: the first maximum, a NaN counting as the maximum */
    if (!isnan(diag[0]))
        for (i = 1; i < 4; ++i) {
            if (isnan(diag[i])) { k = i; break; }
            if (diag[i] > diag[k]) k = i;
        }
    /* the four cases as one for the largest diagonal element a = k - 1 (b, e the next axes,
     * cyclically): the same operations as the four written out (x - y is x + (-y) exactly,
     * and the pair sums are commutative) */
    if (k == 0) {
        s = nb_sqrt(np_maximum(NB_R(1.0) + tr, NB_R(0.0))) * NB_R(2.0);
        q[0] = NB_R(0.25) * s;
        for (i = 0; i < 3; ++i) {
            const int b = next3[i], e = next3[b];
            q[1 + i] = (c[e][b] - c[b][e]) / s;
        }
    } else {
        const int a = k - 1, b = next3[a], e = next3[b];
        nb_real d[3];
        for (i = 0; i < 3; ++i) d[i] = (i == a) ? c[i][i] : -c[i][i];
        s = nb_sqrt(np_maximum(NB_R(1.0) + d[0] + d[1] + d[2], NB_R(0.0))) * NB_R(2.0);
        q[0] = (c[e][b] - c[b][e]) / s;
        q[1 + a] = NB_R(0.25) * s;
        q[1 + b] = (c[a][b] + c[b][a]) / s;
        q[1 + e] = (c[a][e] + c[e][a]) / s;
    }
    n = nb_sqrt(dot3(q, q) + q[3] * q[3]);
    for (i = 0; i < 4; ++i) q[i] /= n;
    if (q[0] < NB_R(0.0))
        for (i = 0; i < 4; ++i) q[i] = -q[i];
}

/* ------------------------------------------------------------------ setup */
void nb_kf1_init(nb_kf1_state *st, const nb_kf1_settings *settings, const nb_real field_ned_ut[3],
                 nb_real gravity) {
    int i, j;
    nb_kf1_set_settings(st, settings);
    for (i = 0; i < 3; ++i) st->m_n[i] = field_ned_ut[i];
    st->g = gravity;
    st->q[0] = NB_R(1.0); st->q[1] = NB_R(0.0); st->q[2] = NB_R(0.0); st->q[3] = NB_R(0.0);
    for (i = 0; i < 3; ++i) st->bias[i] = NB_R(0.0);
    st->mag_bias_z = NB_R(0.0);
    st->dip_error = NB_R(0.0);
    st->n_mag_rejected = 0;
    st->n_reacquired = 0;
    st->mag_avg[0] = st->mag_avg[1] = st->mag_avg[2] = NAN;
    st->mag_avg_bz = NB_R(0.0);
    st->t_mag_bad = st->t_qc_bad = st->t_inno_good = st->t_axial_since = NB_TNAN;
    st->t_heading_since = NB_TNAN;
    st->heading_known = 1;
    for (i = 0; i < NX; ++i)
        for (j = 0; j < NX; ++j) st->P[i][j] = NB_R(0.0);
    st->aligned = 0;
    st->status = NB_KF1_WARM_UP;
    st->n_gated = 0;
    st->q_rel[0] = NB_R(1.0); st->q_rel[1] = NB_R(0.0); st->q_rel[2] = NB_R(0.0); st->q_rel[3] = NB_R(0.0);
    for (i = 0; i < 3; ++i) {
        st->sum_b[i] = NB_ASUM0;
        st->sum_ga[i] = NB_ASUM0;
        st->w_prev[i] = NAN;
        st->vib[i] = NAN;
    }
    st->n_align = 0;
    st->sum_gga = NB_ASUM0;
    st->n_ga = 0;
    st->t0 = NB_TNAN;
    st->t_first = NB_TNAN;
    st->t_prev = NB_TNAN;
    st->dt = NB_R(1e-3);
}

/* the number of settings, and the layouts nb_kf1_set_settings relies on */
#define NB_KF1_ONE(name) +1
#define NB_KF1_NSET (0 NB_KF1_SETTINGS_FIELDS(NB_KF1_ONE))
typedef char nb_kf1_settings_unpadded[sizeof(nb_kf1_settings) == NB_KF1_NSET * sizeof(double) ? 1 : -1];
typedef char nb_kf1_tuning_unpadded[sizeof(nb_kf1_tuning) == NB_KF1_NSET * sizeof(nb_real) ? 1 : -1];

void nb_kf1_set_settings(nb_kf1_state *st, const nb_kf1_settings *settings) {
    static const nb_kf1_settings defaults = NB_KF1_SETTINGS_DEFAULT;
    const nb_kf1_settings *d = settings ? settings : &defaults;
    nb_kf1_tuning *s = &st->s;
    /* one rounding of each value to nb_real (none in the double build), field by field in
     * their common order: the record and the tuning are arrays of their one type each in
     * effect (the typedefs above check that neither has padding; nb_kf1.h declares the
     * fields in the same order in both), so field i is at i * sizeof of its type in both; one
     * loop, not 27 conversions */
    const char *from = (const char *)d;
    char *to = (char *)s;
    int i;
    for (i = 0; i < NB_KF1_NSET; ++i)
        *(nb_real *)(to + (unsigned)i * sizeof(nb_real)) =
            NB_RD(*(const double *)(from + (unsigned)i * sizeof(double)));
}

/* ------------------------------------------------------------------ propagation */
/* _mean_rate: the step's rate, w this sample + (1 - w) the previous (gyro_step_weight) */
static int mean_rate(nb_kf1_state *st, const nb_real gyr[3], nb_real w[3]) {
    int ok = finite3(gyr), i;
    if (ok && finite3(st->w_prev)) {
        const nb_real a = st->s.gyro_step_weight, b = NB_R(1.0) - a;
        for (i = 0; i < 3; ++i) w[i] = a * gyr[i] + b * st->w_prev[i];
    } else if (ok) {
        for (i = 0; i < 3; ++i) w[i] = gyr[i];
    } else if (finite3(st->w_prev)) {
        for (i = 0; i < 3; ++i) w[i] = st->w_prev[i];
    } else {
        for (i = 0; i < 3; ++i) w[i] = NB_R(0.0);
    }
    if (ok)
        for (i = 0; i < 3; ++i) st->w_prev[i] = gyr[i];
    return ok;
}

/* _on_time: the fluxgate reading turned forward by its delay (mag_delay_s) through the step's
 * rate less the gyro bias, Exp(-w d) m (Rodrigues), into out; a non-finite reading as it is */
static void on_time(const nb_kf1_state *st, const nb_real mag[3], const nb_real w[3], nb_real out[3]) {
    nb_real vx, vy, vz, th, kx, ky, kz, c, sn, kd;
    out[0] = mag[0];
    out[1] = mag[1];
    out[2] = mag[2];
    if (!finite3(mag)) return;
    vx = -(w[0] - st->bias[0]) * st->s.mag_delay_s;
    vy = -(w[1] - st->bias[1]) * st->s.mag_delay_s;
    vz = -(w[2] - st->bias[2]) * st->s.mag_delay_s;
    th = nb_sqrt(vx * vx + vy * vy + vz * vz);
    if (!(th > 0)) return;
    kx = vx / th;
    ky = vy / th;
    kz = vz / th;
    c = nb_cos(th);
    sn = nb_sin(th);
    kd = (kx * mag[0] + ky * mag[1] + kz * mag[2]) * (NB_R(1.0) - c);
    out[0] = mag[0] * c + (ky * mag[2] - kz * mag[1]) * sn + kx * kd;
    out[1] = mag[1] * c + (kz * mag[0] - kx * mag[2]) * sn + ky * kd;
    out[2] = mag[2] * c + (kx * mag[1] - ky * mag[0]) * sn + kz * kd;
}

/* _propagate: exact rotation of q and of the attitude error.
 * phi = [[R, -dt I, 0], [0, I, 0], [0, 0, I]] (R = Exp(-[v x]), 3 x 3), so phi P phi^T needs
 * only the attitude rows and columns: with M = R P[0:3, :] - dt P[3:6, :] (the first three
 * rows of phi P), P[0:3, 0:3] <- M[:, 0:3] R^T - dt M[:, 3:6], P[0:3, 3:8] <- M[:, 3:8] and
 * its mirror, the rest unchanged. Every sum keeps the dense product's nonzero terms in the
 * dense order (the terms left out are exact zeros), so the result is the dense product's
 * for finite P; the off-attitude blocks of P are exact mirrors (every step keeps them so),
 * which lets P[3:8, 0:3] be copied from M. */
static void propagate(nb_kf1_state *st, const nb_real w[3], nb_real dt, int gyro_ok, int gap) {
    nb_real r[3][3], M[3][NX], ndt = -dt;
    nb_real vx = (w[0] - st->bias[0]) * dt, vy = (w[1] - st->bias[1]) * dt, vz = (w[2] - st->bias[2]) * dt;
    nb_real q_th, q_b, a;
    int i, j;
    rotate_by(st->q, vx, vy, vz);
    rot_from_vec(-vx, -vy, -vz, r);
    a = st->s.gyro_noise_dps * NB_DEG * dt;
    q_th = a * a;
    a = st->s.gyro_bias_walk_dps_per_sqrt_s * NB_DEG;
    q_b = a * a * dt;
    /* P <- phi P phi^T */
    for (i = 0; i < 3; ++i) {
        const nb_real *p3 = st->P[3 + i];
        for (j = 0; j < NX; ++j)
            M[i][j] = r[i][0] * st->P[0][j] + r[i][1] * st->P[1][j] + r[i][2] * st->P[2][j] + ndt * p3[j];
    }
    for (i = 0; i < 3; ++i)
        for (j = 0; j < 3; ++j)
            st->P[i][j] = dot3(M[i], r[j]) + M[i][3 + j] * ndt;
    for (i = 0; i < 3; ++i)
        for (j = 3; j < NX; ++j) st->P[i][j] = st->P[j][i] = M[i][j];
#ifdef NB_SINGLE
    /* float rounds P[i][j] and P[j][i] of the attitude block apart; between the
     * (symmetrising) Joseph updates, e.g. through a run of shocks, keep P symmetric */
    for (i = 0; i < 3; ++i)
        for (j = i + 1; j < 3; ++j) st->P[i][j] = st->P[j][i] = NB_R(0.5) * (st->P[i][j] + st->P[j][i]);
#endif
    /* the low-passed fluxgate reading turns with the tool */
    {
        nb_real m0 = st->mag_avg[0], m1 = st->mag_avg[1], m2 = st->mag_avg[2];
        for (i = 0; i < 3; ++i) st->mag_avg[i] = r[i][0] * m0 + r[i][1] * m1 + r[i][2] * m2;
    }
    st->P[0][0] += q_th;
    st->P[1][1] += q_th;
    st->P[2][2] += q_th;
    st->P[3][3] += q_b;
    st->P[4][4] += q_b;
    st->P[5][5] += q_b;
    if (!gyro_ok || gap) {
        st->mag_avg[0] = st->mag_avg[1] = st->mag_avg[2] = NAN;
        /* the rotation over this step is not known: open the attitude, mostly about z */
        a = NB_PI * dt;
        st->P[2][2] += a * a + NB_R(0.01);
        a = NB_R(0.05) * dt;
        st->P[0][0] += a * a;
        st->P[1][1] += a * a;
    }
}

/* _rephase: after a gap, turn the estimate about body z so that the predicted radial field
 * points where the measured one does; the covariance about z restarts at rephase_deg */
static void rephase(nb_kf1_state *st, const nb_real mag[3]) {
    nb_real c[3][3], hm[3], fl, d, r[4], out[4];
    int i, j;
    dcm(st->q, c);
    for (i = 0; i < 3; ++i) {
        hm[i] = NB_R(0.0);
        for (j = 0; j < 3; ++j) hm[i] += c[j][i] * st->m_n[j];
    }
    fl = NB_R(0.1) * norm3(st->m_n);
    if (nb_sqrt(hm[0] * hm[0] + hm[1] * hm[1]) < fl || nb_sqrt(mag[0] * mag[0] + mag[1] * mag[1]) < fl) return;
    d = nb_atan2(hm[1], hm[0]) - nb_atan2(mag[1], mag[0]);
    r[0] = nb_cos(NB_R(0.5) * d);
    r[1] = NB_R(0.0);
    r[2] = NB_R(0.0);
    r[3] = nb_sin(NB_R(0.5) * d);
    qmul(st->q, r, out);
    qnorm(out, st->q);
    for (i = 0; i < NX; ++i) {
        st->P[2][i] = NB_R(0.0);
        st->P[i][2] = NB_R(0.0);
    }
    d = st->s.rephase_deg * NB_DEG;
    st->P[2][2] = d * d;
}

/* ------------------------------------------------------------------ alignment */
/* _reset_field_average: the field's average starts again (the accelerometers' goes on) */
static void reset_field_average(nb_kf1_state *st) {
    st->n_align = 0;
    st->sum_b[0] = st->sum_b[1] = st->sum_b[2] = NB_ASUM0;
}

static void reset_alignment(nb_kf1_state *st) {
    int i;
    reset_field_average(st);
    for (i = 0; i < 3; ++i) st->sum_ga[i] = NB_ASUM0;
    st->n_ga = 0;
    st->sum_gga = NB_ASUM0;
    st->q_rel[0] = NB_R(1.0); st->q_rel[1] = NB_R(0.0); st->q_rel[2] = NB_R(0.0); st->q_rel[3] = NB_R(0.0);
}

/* _accumulate_alignment: de-rotate into the window's first frame and sum: the accelerometer
 * reading the vibration estimate learns from (acc_raw, or acc with noise_of_assisted_reading),
 * the finite fluxgate readings */
static void accumulate_alignment(nb_kf1_state *st, const nb_real w[3], nb_real dt, const nb_real acc[3],
                                 const nb_real mag[3], const nb_real acc_raw[3]) {
    nb_real c[3][3];
    const nb_real *a = (acc_raw == NULL || st->s.noise_of_assisted_reading != NB_R(0.0)) ? acc : acc_raw;
    int i, have_c = 0;
    if (st->n_ga > 0 || st->n_align > 0) rotate_by(st->q_rel, w[0] * dt, w[1] * dt, w[2] * dt);
#ifdef NB_SINGLE
    /* the single build: float sums about the window's first de-rotated readings (the pivots):
     * the spread is summed as squares of the small deviations, with no cancellation of ~g^2,
     * and the sums of small values lose little to float rounding; no double arithmetic */
    if (finite3(acc) && finite3(a)) {
        nb_real y[3], d2 = NB_R(0.0);
        dcm(st->q_rel, c);
        have_c = 1;
        for (i = 0; i < 3; ++i) y[i] = dot3(c[i], a);
        if (st->n_ga == 0)
            for (i = 0; i < 3; ++i) st->piv_a[i] = y[i];
        for (i = 0; i < 3; ++i) {
            const nb_real d = y[i] - st->piv_a[i];
            st->sum_ga[i] += d;
            d2 += d * d;
        }
        st->sum_gga += d2;
        st->n_ga += 1;
    }
    if (finite3(mag)) {
        if (!have_c) dcm(st->q_rel, c);
        for (i = 0; i < 3; ++i) {
            const nb_real y = dot3(c[i], mag);
            if (st->n_align == 0) st->piv_b[i] = y;
            st->sum_b[i] += y - st->piv_b[i];
        }
        st->n_align += 1;
    }
#else
    if (finite3(acc) && finite3(a)) {
        /* the sums in double: a float square of a float reading is exact in double */
        double aa = (double)a[0] * (double)a[0] + (double)a[1] * (double)a[1] + (double)a[2] * (double)a[2];
        dcm(st->q_rel, c);
        have_c = 1;
        for (i = 0; i < 3; ++i) st->sum_ga[i] += (double)dot3(c[i], a);
        st->sum_gga += aa;
        st->n_ga += 1;
    }
    if (finite3(mag)) {
        if (!have_c) dcm(st->q_rel, c);
        for (i = 0; i < 3; ++i) st->sum_b[i] += (double)dot3(c[i], mag);
        st->n_align += 1;
    }
#endif
}

/* the spread of |acc|^2 about the squared mean de-rotated acceleration, floored at 3 x the
 * noise floor fl: var_total of _align_sigma and _start, formed in double (the difference of
 * two ~g^2 whose spread is the vibration variance) and only then nb_real */
#ifdef NB_SINGLE
/* the single build: the sums are about the pivot, sum_gg of the squared deviations */
static nb_real spread(const nb_asum sum_g[3], nb_asum sum_gg, nb_real n, nb_real fl) {
    nb_real g0[3], v;
    int i;
    for (i = 0; i < 3; ++i) g0[i] = sum_g[i] / n;
    v = sum_gg / n - dot3(g0, g0);
    return (fl > v) ? fl : v; /* py_max(v, fl) */
}
#else
static nb_real spread(const double sum_g[3], double sum_gg, double n, double fl) {
    double g0[3], v;
    int i;
    for (i = 0; i < 3; ++i) g0[i] = sum_g[i] / n;
    v = sum_gg / n - dot3(g0, g0);
    return (nb_real)((fl > v) ? fl : v); /* py_max(v, fl) */
}
#endif

/* _field_direction: the reference field's direction in the tool frame, C^T m_n / |m_n|, as the
 * rotation q* m q (no DCM: t = -2 (q_v x m), b = m + q0 t - q_v x t; the Python's C^T m_n to
 * rounding) */
static void field_direction(const nb_kf1_state *st, nb_real b[3]) {
    const nb_real *m = st->m_n, *q = st->q;
    const nb_real F = norm3(m);
    nb_real t[3];
    t[0] = NB_R(-2.0) * (q[2] * m[2] - q[3] * m[1]);
    t[1] = NB_R(-2.0) * (q[3] * m[0] - q[1] * m[2]);
    t[2] = NB_R(-2.0) * (q[1] * m[1] - q[2] * m[0]);
    b[0] = (m[0] + q[0] * t[0] - (q[2] * t[2] - q[3] * t[1])) / F;
    b[1] = (m[1] + q[0] * t[1] - (q[3] * t[0] - q[1] * t[2])) / F;
    b[2] = (m[2] + q[0] * t[2] - (q[1] * t[1] - q[2] * t[0])) / F;
}

/* _align_spread: the accelerometer's spread about its de-rotated mean, (m/s^2)^2 */
static nb_real align_spread(const nb_kf1_state *st) {
#ifdef NB_SINGLE
    const nb_real a = st->s.accel_noise_ms2;
    return spread(st->sum_ga, st->sum_gga, NB_COUNT(st->n_ga), NB_R(3.0) * a * a);
#else
    double a = (double)st->s.accel_noise_ms2;
    return spread(st->sum_ga, st->sum_gga, (double)st->n_ga, 3.0 * a * a);
#endif
}

/* _align_sigma: 1 sigma (rad) the average pins the attitude to, from the spread var_total */
static nb_real align_sigma(const nb_kf1_state *st, nb_real var_total) {
    return nb_sqrt(var_total / NB_R(3.0) / NB_COUNT(st->n_ga)) / st->g;
}

/* P[0:3, 0:3] += s2 v v^T (each term s2 (v[i] v[j])) */
static void add_outer(nb_real P[][NX], nb_real s2, const nb_real v[3]) {
    int i, j;
    for (i = 0; i < 3; ++i)
        for (j = 0; j < 3; ++j) P[i][j] += s2 * (v[i] * v[j]);
}

/* _open_heading_toolface: add s2 (rad^2) about the vertical and about the tool axis (its part
 * orthogonal to the vertical): the two rotations that leave inclination */
static void open_heading_toolface(nb_kf1_state *st, nb_real s2) {
    nb_real c[3][3], gb[3], ci, si, u2[3];
    int i;
    dcm(st->q, c);
    for (i = 0; i < 3; ++i) gb[i] = c[2][i];
    ci = gb[2];
    si = nb_sqrt(py_max(NB_R(1.0) - ci * ci, NB_R(0.0)));
    add_outer(st->P, s2, gb);
    if (si > NB_R(1e-9)) {
        u2[0] = (NB_R(0.0) - ci * gb[0]) / si;
        u2[1] = (NB_R(0.0) - ci * gb[1]) / si;
        u2[2] = (NB_R(1.0) - ci * gb[2]) / si;
        add_outer(st->P, s2, u2);
    }
}

/* _start: the common end of an alignment: C_bn = c0 at the window's first sample carried to
 * now, the vibration estimate and the initial covariance (the gravity average's own) */
static void start(nb_kf1_state *st, nb_real c0[3][3]) {
    const nb_kf1_tuning *s = &st->s;
    nb_real q0[4], r[4], var_noise, s_att, a;
    int i, j;
    var_noise = align_spread(st);
    s_att = py_min(py_max(align_sigma(st, var_noise), NB_ALIGN_SIGMA_MIN_DEG * NB_DEG), NB_R(30.0) * NB_DEG);
    quat_from_dcm(c0, q0);
    qmul(q0, st->q_rel, r);
    qnorm(r, st->q);
    for (i = 0; i < 3; ++i) st->vib[i] = var_noise / NB_R(3.0);
    for (i = 0; i < NX; ++i)
        for (j = 0; j < NX; ++j) st->P[i][j] = NB_R(0.0);
    st->P[0][0] = st->P[1][1] = st->P[2][2] = s_att * s_att;
    a = s->gyro_bias_dps * NB_DEG;
    st->P[3][3] = st->P[4][4] = st->P[5][5] = a * a;
    st->P[6][6] = s->axial_mag_bias_ut * s->axial_mag_bias_ut;
    a = s->mag_dip_sigma_deg * NB_DEG;
    st->P[7][7] = a * a;
    st->aligned = 1;
}

/* _finish_alignment: TRIAD on the means (field first if the mean field's total passes QC, else gravity
 * first with heading and toolface opened), an honest initial covariance; the row's status */
static int finish_alignment(nb_kf1_state *st, nb_time t) {
    const nb_kf1_tuning *s = &st->s;
    nb_real g0[3], b0[3], gn[3], c0[3][3];
    nb_real a, F, bn, gnorm;
    int i, j, field_ok = 0;
    for (i = 0; i < 3; ++i) {
        g0[i] = ALIGN_MEAN(st->sum_ga[i], st->piv_a[i], st->n_ga);
        b0[i] = ALIGN_MEAN(st->sum_b[i], st->piv_b[i], st->n_align);
    }
    F = norm3(st->m_n);
    bn = norm3(b0);
    gnorm = norm3(g0);
    if (bn > NB_R(0.0) && gnorm > NB_R(0.0)) {
        /* the total field only: the dip would read the averaged gravity's tilt (see Python) */
        nb_real tol_b = s->mag_total_tol_ut + NB_R(2.0) * nb_fabs(b0[2] / bn) * s->axial_mag_bias_ut;
        field_ok = nb_fabs(bn - F) <= tol_b;
    }
    gn[0] = NB_R(0.0); gn[1] = NB_R(0.0); gn[2] = st->g;
    if (field_ok)
        triad(b0, g0, st->m_n, gn, c0);
    else
        triad(g0, b0, gn, st->m_n, c0);
    start(st, c0);
    if (field_ok) {
        /* the field exact, the rotation about it from gravity's part across it: 1/cos dip */
        nb_real cd = py_max(nb_hypot(st->m_n[0], st->m_n[1]) / F, NB_R(1e-3));
        nb_real p0 = st->P[0][0], k = NB_R(1.0) / (cd * cd) - NB_R(1.0), b[3];
        field_direction(st, b);
        for (i = 0; i < 3; ++i)
            for (j = 0; j < 3; ++j) st->P[i][j] = p0 * ((i == j ? NB_R(1.0) : NB_R(0.0)) + k * (b[i] * b[j]));
        return NB_KF1_OK;
    }
    a = NB_R(30.0) * NB_DEG;
    open_heading_toolface(st, a * a);
    st->t_mag_bad = t;
    st->n_mag_rejected += 1;
    return NB_KF1_MAG_DISTURBED;
}

/* _finish_gravity_alignment: no usable fluxgate reading for align_wait_s: gravity alone, an
 * arbitrary heading with its sigma opened to 180 degrees */
static int finish_gravity_alignment(nb_kf1_state *st) {
    nb_real g0[3], gn[3], ref[3], c0[3][3], c[3][3], gb[3], gnorm;
    int i;
    for (i = 0; i < 3; ++i) g0[i] = ALIGN_MEAN(st->sum_ga[i], st->piv_a[i], st->n_ga);
    /* any body vector not along gravity fixes the (arbitrary) rotation about it */
    gnorm = norm3(g0);
    ref[0] = NB_R(0.0); ref[1] = NB_R(0.0); ref[2] = NB_R(0.0);
    if (nb_fabs(g0[0]) < NB_R(0.9) * gnorm) ref[0] = NB_R(1.0); else ref[1] = NB_R(1.0);
    gn[0] = NB_R(0.0); gn[1] = NB_R(0.0); gn[2] = st->g;
    triad(g0, ref, gn, st->m_n, c0);
    start(st, c0);
    dcm(st->q, c);
    for (i = 0; i < 3; ++i) gb[i] = c[2][i];
    add_outer(st->P, NB_PI * NB_PI, gb);
    st->heading_known = 0;
    st->t_heading_since = NB_TNAN;
    return NB_KF1_NO_HEADING;
}

/* ------------------------------------------------------------------ update */
/* Both updates have NM = 3 rows; their Jacobians (NM x NX) can be nonzero only in the columns
 * listed here, ascending: the attitude (accelerometers), and the attitude, axial bias and dip
 * (fluxgates). The products below run over these columns only, each sum keeping the dense
 * product's nonzero terms in the dense order (a term left out is an exact zero), so the
 * results are the dense products' for finite values. */
#define NM 3
#define NC_MAX 5
static const unsigned char cols_acc[3] = {0, 1, 2}, nons_acc[5] = {3, 4, 5, 6, 7};
static const unsigned char cols_mag[5] = {0, 1, 2, 6, 7}, nons_mag[3] = {3, 4, 5};

/* Solve S X = B for X (NM x NM, NM x NX) by Gaussian elimination with partial pivoting (as
 * LAPACK's dgesv), written out for NM = 3 (nr right-hand sides of NX: 1 or NX). S and B are
 * overwritten. */
static void solve_n(nb_real S[NM][NM], nb_real B[NM][NX], int nr) {
    int col, row, j, p;
    for (col = 0; col < NM - 1; ++col) {
        nb_real best = nb_fabs(S[col][col]);
        p = col;
        for (row = col + 1; row < NM; ++row)
            if (nb_fabs(S[row][col]) > best) {
                best = nb_fabs(S[row][col]);
                p = row;
            }
        if (p != col) {
            for (j = 0; j < NM; ++j) { nb_real t = S[col][j]; S[col][j] = S[p][j]; S[p][j] = t; }
            for (j = 0; j < nr; ++j) { nb_real t = B[col][j]; B[col][j] = B[p][j]; B[p][j] = t; }
        }
        for (row = col + 1; row < NM; ++row) {
            nb_real f = S[row][col] / S[col][col];
            for (j = col + 1; j < NM; ++j) S[row][j] -= f * S[col][j];
            for (j = 0; j < nr; ++j) B[row][j] -= f * B[col][j];
        }
    }
    for (j = 0; j < nr; ++j) {
        nb_real b2 = B[2][j] / S[2][2];
        nb_real b1 = (B[1][j] - S[1][2] * b2) / S[1][1];
        B[0][j] = ((B[0][j] - S[0][1] * b1) - S[0][2] * b2) / S[0][0];
        B[1][j] = b1;
        B[2][j] = b2;
    }
}

static void solve(nb_real S[NM][NM], nb_real B[NM][NX]) { solve_n(S, B, NX); }

/* Solve S x = b in place (NM x NM, one right-hand side): solve() on one column */
static void solve_vec(nb_real S[NM][NM], nb_real b[NM]) {
    nb_real B[NM][NX];
    int i;
    for (i = 0; i < NM; ++i) B[i][0] = b[i];
    solve_n(S, B, 1);
    for (i = 0; i < NM; ++i) b[i] = B[i][0];
}

/* acc += sum_t a[t] b[t stride] over t < nc (nc = 3 or 5), the terms in order, unrolled */
#define DOT_NC(acc, a, b, stride, nc)                                   \
    do {                                                                \
        (acc) += (a)[0] * (b)[0];                                       \
        (acc) += (a)[1] * (b)[(stride)];                                \
        (acc) += (a)[2] * (b)[2 * (stride)];                            \
        if ((nc) > 3) {                                                 \
            (acc) += (a)[3] * (b)[3 * (stride)];                        \
            (acc) += (a)[4] * (b)[4 * (stride)];                        \
        }                                                               \
    } while (0)

/* For H (NM x NX) nonzero only in the nc columns cols and P symmetric: HP = H P (= (P H^T)^T)
 * and S = H P H^T + diag(R), its upper triangle mirrored */
static void hph(nb_real P[NX][NX], nb_real H[NM][NX], const unsigned char *cols, int nc, const nb_real R[NM],
                nb_real HP[NM][NX], nb_real S[NM][NM]) {
    nb_real Hc[NM][NC_MAX], HPc[NC_MAX];
    const nb_real *rows[NC_MAX];
    int i, j, t;
    for (t = 0; t < nc; ++t) {
        for (i = 0; i < NM; ++i) Hc[i][t] = H[i][cols[t]];
        rows[t] = P[cols[t]];
    }
    for (j = 0; j < NM; ++j) lincomb(HP[j], NULL, nc, Hc[j], rows);
    for (j = 0; j < NM; ++j) {
        for (t = 0; t < nc; ++t) HPc[t] = HP[j][cols[t]];
        for (i = 0; i <= j; ++i) {
            nb_real acc_ = NB_R(0.0);
            DOT_NC(acc_, Hc[i], HPc, 1, nc);
            S[i][j] = S[j][i] = acc_;
        }
    }
    for (i = 0; i < NM; ++i) S[i][i] += R[i];
}

/* _kalman: one EKF update on the NM rows Hs (nonzero only in the nc columns cols, the other
 * nn columns being nons; Joseph form, valid for any gain). proj3 (or NULL: identity) scales
 * the attitude rows of the gain; axial = 0 zeroes its axial-bias row (proj of the Python
 * method: identity elsewhere). dx receives the state correction.
 * P is symmetric, so its columns at cols are its rows there. A = I - K H is the identity but
 * in the columns cols: A = I + G E^T with G = -K H[:, cols] (NX x nc; its columns the rows
 * GT[t]) and E the columns cols of I, so A x = x + G (x at cols). The Joseph product
 * A P A^T + K R K^T is A W + K R K^T with W = P A^T, W[i] = P[i] + sum_t P[i][cols[t]] GT[t];
 * row j of the new P is W[j] + sum_t G[j][t] W[cols[t]] + sum_k (K R)[j][k] K^T[k]. The new P
 * is symmetric: its rows at cols in full, and of the block at nons x nons the upper triangle
 * (for which W is needed only at nons x nons); the rest mirrored. */
static void kalman(nb_kf1_state *st, nb_real Hs[NM][NX], const nb_real Rs[NM], const nb_real zs[NM],
                   const unsigned char *cols, int nc, const unsigned char *nons, int nn, nb_real proj3[3][3],
                   int axial, nb_real HP0[NM][NX], nb_real S0[NM][NM], nb_real dx[NX]) {
    /* the stack is the firmware's RAM: the new P is formed in P itself (each part of P is
     * read before it is written) */
    nb_real (*P)[NX] = st->P;
    nb_real S[NM][NM], KT[NM][NX], GT[NC_MAX][NX], W[NC_MAX][NX], Hc[NM][NC_MAX], coef[NC_MAX + NM];
    const nb_real *rows[NC_MAX + NM];
    int i, j, k, t, u, v;
    for (t = 0; t < nc; ++t)
        for (k = 0; k < NM; ++k) Hc[k][t] = Hs[k][cols[t]];
    /* K^T = S^-1 (P Hs^T)^T with S = Hs P Hs^T + Rs; (P Hs^T)^T = Hs P (given: HP0, S0) */
    if (HP0) {
        for (i = 0; i < NM; ++i)
            for (j = 0; j < NX; ++j) KT[i][j] = HP0[i][j];
        for (i = 0; i < NM; ++i)
            for (j = 0; j < NM; ++j) S[i][j] = S0[i][j];
    } else {
        hph(P, Hs, cols, nc, Rs, KT, S);
    }
    solve(S, KT);
    if (proj3)
        for (j = 0; j < NM; ++j) {
            nb_real k0 = KT[j][0], k1 = KT[j][1], k2 = KT[j][2];
            for (i = 0; i < 3; ++i) KT[j][i] = proj3[i][0] * k0 + proj3[i][1] * k1 + proj3[i][2] * k2;
        }
    if (!axial)
        for (j = 0; j < NM; ++j) KT[j][6] = NB_R(0.0);
    for (k = 0; k < NM; ++k) rows[k] = KT[k];
    lincomb(dx, NULL, NM, zs, rows);
    /* GT[t] = -(K Hs)[:, cols[t]] */
    for (t = 0; t < nc; ++t) {
        for (k = 0; k < NM; ++k) coef[k] = -Hc[k][t];
        lincomb(GT[t], NULL, NM, coef, rows);
    }
    /* W = P A^T at the rows cols */
    for (t = 0; t < nc; ++t) rows[t] = GT[t];
    for (u = 0; u < nc; ++u) {
        for (t = 0; t < nc; ++t) coef[t] = P[cols[u]][cols[t]];
        lincomb(W[u], P[cols[u]], nc, coef, rows);
    }
    /* the new P at nons x nons, upper triangle (reads P there and at nons x cols only) */
    for (u = 0; u < nn; ++u) {
        nb_real pj[NC_MAX], gj[NC_MAX], krj[NM];
        j = nons[u];
        for (t = 0; t < nc; ++t) {
            pj[t] = P[j][cols[t]];
            gj[t] = GT[t][j];
        }
        for (k = 0; k < NM; ++k) krj[k] = KT[k][j] * Rs[k];
        for (v = u; v < nn; ++v) {
            nb_real acc_;
            i = nons[v];
            acc_ = P[j][i];
            DOT_NC(acc_, pj, &GT[0][i], NX, nc); /* W[j][i] */
            DOT_NC(acc_, gj, &W[0][i], NX, nc);
            DOT_NC(acc_, krj, &KT[0][i], NX, NM);
            P[j][i] = P[i][j] = acc_;
        }
    }
    /* the new P at the rows cols */
    for (t = 0; t < nc; ++t) rows[t] = W[t];
    for (k = 0; k < NM; ++k) rows[nc + k] = KT[k];
    for (u = 0; u < nc; ++u) {
        j = cols[u];
        for (t = 0; t < nc; ++t) coef[t] = GT[t][j];
        for (k = 0; k < NM; ++k) coef[nc + k] = KT[k][j] * Rs[k];
        lincomb(P[j], W[u], nc + NM, coef, rows);
    }
    /* symmetric: cols x cols the mean of the two sums, nons x cols mirrored */
    for (u = 0; u < nc; ++u) {
        j = cols[u];
        for (t = u + 1; t < nc; ++t) {
            i = cols[t];
            P[j][i] = P[i][j] = NB_R(0.5) * (P[j][i] + P[i][j]);
        }
        for (v = 0; v < nn; ++v) P[nons[v]][j] = P[j][nons[v]];
    }
}

/* the correction dx of an update to the gyro bias, the axial bias and the dip error (the
 * attitude's is the caller's) */
static void correct_biases(nb_kf1_state *st, const nb_real dx[NX]) {
    int i;
    for (i = 0; i < 3; ++i) st->bias[i] += dx[3 + i];
    st->mag_bias_z += dx[6];
    st->dip_error += dx[7];
}

/* _accel_update: 0 when the sample is a shock (only the vibration estimate learns) */
static int accel_update(nb_kf1_state *st, const nb_real acc[3], const nb_real acc_raw[3]) {
    nb_real c[3][3], hg[3], H[NM][NX], Rd[NM], z[NM], dx[NX];
    /* vibration from the raw accelerometer innovation (before any pre-filter), or from the
     * reading given (noise_of_assisted_reading) */
    const nb_real *araw = acc_raw && st->s.noise_of_assisted_reading == NB_R(0.0) ? acc_raw : acc;
    /* at most a fifth per sample: after a gap dt/tc is large, and one sample must never
     * replace the estimate (its own square would then be its noise) */
    nb_real lam = py_min(NB_R(0.2), st->dt / st->s.vibration_tc_s);
    nb_real floor_ = st->s.accel_noise_ms2 * st->s.accel_noise_ms2;
    nb_real gate = st->s.gate_sigma * st->s.gate_sigma;
    nb_real e2[3], r_acc[3], lim[3];
    int shock = 0, i, j;
    dcm(st->q, c);
    for (i = 0; i < 3; ++i) hg[i] = c[2][i] * st->g;
    for (i = 0; i < 3; ++i) {
        nb_real e = araw[i] - hg[i];
        r_acc[i] = np_maximum(st->vib[i], floor_);
        e2[i] = e * e;
        lim[i] = gate * r_acc[i];
        if (e2[i] > lim[i]) shock = 1;
    }
    /* the vibration estimate always learns (clipped) */
    for (i = 0; i < 3; ++i) st->vib[i] += lam * (np_minimum(e2[i], lim[i]) - st->vib[i]);
    if (shock) {
        st->n_gated += 1;
        return 0;
    }
    for (i = 0; i < 3; ++i)
        for (j = 0; j < NX; ++j) H[i][j] = NB_R(0.0);
    skew_into(H, 0, hg);
    for (i = 0; i < 3; ++i) {
        Rd[i] = r_acc[i]; /* the estimate before this sample */
        z[i] = acc[i] - hg[i];
    }
    kalman(st, H, Rd, z, cols_acc, 3, nons_acc, 5, NULL, 1, NULL, NULL, dx);
    rotate_by(st->q, dx[0], dx[1], dx[2]);
    correct_biases(st, dx);
    return 1;
}

/* _field_nav: the reference field with the dip error so far, and its dip derivative; *hxy
 * receives the reference's horizontal intensity hypot(m_n[0], m_n[1]) */
static void field_nav(const nb_kf1_state *st, nb_real m_eff[3], nb_real dm[3], nb_real *hxy) {
    const nb_real *m = st->m_n;
    nb_real F = norm3(m);
    nb_real h = nb_hypot(m[0], m[1]);
    nb_real cd = NB_R(1.0), sd = NB_R(0.0), dip, c, s;
    if (h > 0) {
        cd = m[0] / h;
        sd = m[1] / h;
    }
    *hxy = h;
    dip = nb_atan2(m[2], h) + st->dip_error;
    c = nb_cos(dip);
    s = nb_sin(dip);
    m_eff[0] = F * c * cd;
    m_eff[1] = F * c * sd;
    m_eff[2] = F * s;
    dm[0] = -F * s * cd;
    dm[1] = -F * s * sd;
    dm[2] = F * c;
}

/* _mag_model: predicted fluxgate reading hm and its Jacobian rows H (3 x NX) at C_bn = c */
static void mag_model(const nb_kf1_state *st, nb_real c[3][3], nb_real hm[3], nb_real H[NM][NX], nb_real m_eff[3],
                      nb_real *hxy) {
    nb_real dm[3], hm_field[3];
    int i, j;
    field_nav(st, m_eff, dm, hxy);
    for (i = 0; i < 3; ++i) {
        hm_field[i] = c[0][i] * m_eff[0] + c[1][i] * m_eff[1] + c[2][i] * m_eff[2];
        hm[i] = hm_field[i];
    }
    hm[2] += st->mag_bias_z;
    for (i = 0; i < 3; ++i)
        for (j = 0; j < NX; ++j) H[i][j] = NB_R(0.0);
    skew_into(H, 0, hm_field);
    H[2][6] = NB_R(1.0);
    for (i = 0; i < 3; ++i) H[i][7] = c[0][i] * dm[0] + c[1][i] * dm[1] + c[2][i] * dm[2];
}

/* _reacquire_heading: TRIAD with gravity exact, the fluxgates fixing the heading */
static void reacquire_heading(nb_kf1_state *st, const nb_real mc[3], const nb_real m_eff[3]) {
    nb_real c[3][3], gbody[3], gn[3], cn[3][3], gb[3], q0[4], a;
    int i;
    dcm(st->q, c);
    for (i = 0; i < 3; ++i) gbody[i] = c[2][i] * st->g;
    gn[0] = NB_R(0.0); gn[1] = NB_R(0.0); gn[2] = st->g;
    triad(gbody, mc, gn, m_eff, cn);
    quat_from_dcm(cn, q0);
    qnorm(q0, st->q);
    dcm(st->q, c);
    for (i = 0; i < 3; ++i) gb[i] = c[2][i];
    a = st->s.reopen_deg * NB_DEG;
    add_outer(st->P, a * a, gb);
    st->n_reacquired += 1;
}

/* _dip_sigma_of_tilt: 1 sigma (rad) of the dip a field direction mh shows against the
 * filter's vertical gb, from the attitude covariance (the tilt about mh x gb) */
static nb_real dip_sigma_of_tilt(const nb_kf1_state *st, const nb_real mh[3], const nb_real gb[3], nb_real cos_dip) {
    nb_real x[3], xpx = NB_R(0.0);
    int i, j;
    cross3(mh, gb, x);
    for (i = 0; i < 3; ++i)
        for (j = 0; j < 3; ++j) xpx += x[i] * st->P[i][j] * x[j];
    return nb_sqrt(py_max(xpx, NB_R(0.0))) / cos_dip;
}

/* the field test of acquire_heading and mag_check: a reading of norm nb and direction mh
 * (sd: its direction's dot product with gb, before the clamp) against the reference's total
 * field F and dip, both tolerances widened by the axial bias's and the tilt's sigma; 1 when it
 * passes; *sig_tilt receives the dip's sigma from the tilt */
static int field_qc(const nb_kf1_state *st, const nb_real gb[3], const nb_real mh[3], nb_real nb, nb_real F,
                    nb_real sd, nb_real *sig_tilt) {
    const nb_kf1_tuning *s = &st->s;
    nb_real sin_dip = py_min(NB_R(1.0), py_max(-NB_R(1.0), sd));
    nb_real cos_dip = py_max(nb_sqrt(NB_R(1.0) - sin_dip * sin_dip), NB_R(1e-3));
    nb_real ddip_db = nb_fabs(gb[2] - sin_dip * mh[2]) / nb / cos_dip; /* rad/uT */
    nb_real sig_bz = nb_sqrt(py_max(st->P[6][6], NB_R(0.0)));
    nb_real tol_b, tol_d;
    *sig_tilt = dip_sigma_of_tilt(st, mh, gb, cos_dip);
    tol_b = s->mag_total_tol_ut + NB_R(2.0) * nb_fabs(mh[2]) * sig_bz;
    tol_d = s->mag_dip_tol_deg * NB_DEG + NB_R(2.0) * (*sig_tilt + ddip_db * sig_bz);
    return nb_fabs(nb - F) <= tol_b && nb_fabs(nb_asin(sin_dip) - nb_asin(st->m_n[2] / F)) <= tol_d;
}

/* _acquire_heading: heading unknown; once the field has passed QC (total field, dip against the
 * filter's gravity) on every sample for mag_return_s, solve the heading from it; 1 when done */
static int acquire_heading(nb_kf1_state *st, nb_time t, const nb_real mag[3]) {
    const nb_kf1_tuning *s = &st->s;
    nb_real c[3][3], gb[3], mc[3], mh[3], m_eff[3], dm[3], hxy, proj[3][3], T[3][NX];
    nb_real F, nb, sig_tilt;
    int good = 0, i, j, k;
    dcm(st->q, c);
    for (i = 0; i < 3; ++i) gb[i] = c[2][i];
    F = norm3(st->m_n);
    mc[0] = mag[0];
    mc[1] = mag[1];
    mc[2] = mag[2] - st->mag_bias_z;
    nb = norm3(mc);
    if (nb > NB_R(0.0)) {
        for (i = 0; i < 3; ++i) mh[i] = mc[i] / nb;
        good = field_qc(st, gb, mh, nb, F, dot3(mc, gb) / nb, &sig_tilt);
    }
    if (!good) {
        st->t_heading_since = NB_TNAN;
        return 0;
    }
    if (!time_set(st->t_heading_since)) st->t_heading_since = t;
    if (since(t, st->t_heading_since) < s->mag_return_s) return 0;
    /* drop the unknown rotation about the vertical from P (the vertical in the tool frame is
     * kept), then solve the heading and give it reopen_deg */
    for (i = 0; i < 3; ++i)
        for (j = 0; j < 3; ++j) proj[i][j] = ((i == j) ? NB_R(1.0) : NB_R(0.0)) - gb[i] * gb[j];
    for (i = 0; i < 3; ++i)
        for (j = 0; j < NX; ++j) {
            nb_real acc_ = NB_R(0.0);
            for (k = 0; k < 3; ++k) acc_ += proj[i][k] * st->P[k][j];
            T[i][j] = acc_;
        }
    for (i = 0; i < 3; ++i)
        for (j = 0; j < 3; ++j) {
            nb_real acc_ = NB_R(0.0);
            for (k = 0; k < 3; ++k) acc_ += T[i][k] * proj[k][j];
            st->P[i][j] = acc_;
        }
    for (i = 0; i < 3; ++i)
        for (j = 3; j < NX; ++j) {
            st->P[i][j] = T[i][j];
            st->P[j][i] = T[i][j];
        }
    field_nav(st, m_eff, dm, &hxy);
    reacquire_heading(st, mc, m_eff);
    st->heading_known = 1;
    st->mag_avg[0] = st->mag_avg[1] = st->mag_avg[2] = NAN;
    st->t_mag_bad = st->t_qc_bad = st->t_axial_since = NB_TNAN;
    st->t_inno_good = t;
    return 1;
}

/* _axial_observable: the tool axis lies out of the plane perpendicular to the magnetic
 * meridian by at least axial_bias_min_obs (hxy: hypot(m_n[0], m_n[1]), from field_nav) */
static int axial_observable(const nb_kf1_state *st, nb_real c[3][3], nb_real hxy) {
    nb_real hn = py_max(hxy, NB_R(1e-12));
    nb_real hh0 = st->m_n[0] / hn, hh1 = st->m_n[1] / hn;
    nb_real dz = c[0][2] * -hh1 + c[1][2] * hh0; /* tool axis . magnetic east */
    return nb_sqrt(py_max(NB_R(1.0) - dz * dz, NB_R(0.0))) >= st->s.axial_bias_min_obs;
}

/* _axial_step: the axial-bias change that makes the low-passed field the reference (NaN: none) */
static nb_real axial_step(const nb_kf1_state *st, const nb_real avg[3], nb_real c[3][3], nb_real F, nb_real tol_dip,
                         const nb_real nu[3], nb_real S[NM][NM], nb_real hxy) {
    const nb_kf1_tuning *s = &st->s;
    nb_real h2, z_new, db, sin_dip, dip, v[NM], Sc[NM][NM], d2;
    int i, j;
    if (s->axial_mag_bias_ut <= NB_R(0.0)) return NAN;
    if (!axial_observable(st, c, hxy)) return NAN;
    h2 = F * F - avg[0] * avg[0] - avg[1] * avg[1];
    if (!(h2 > NB_R(0.0))) return NAN;
    z_new = nb_copysign(nb_sqrt(h2), avg[2]);
    db = avg[2] - z_new;
    if (!(nb_fabs(db) >= s->mag_total_tol_ut)) return NAN;
    sin_dip = (avg[0] * c[2][0] + avg[1] * c[2][1] + z_new * c[2][2]) / F;
    dip = nb_asin(py_min(NB_R(1.0), py_max(-NB_R(1.0), sin_dip))) - nb_asin(st->m_n[2] / F);
    if (!(nb_fabs(dip) <= tol_dip)) return NAN;
    v[0] = nu[0];
    v[1] = nu[1];
    v[2] = nu[2] - db;
    for (i = 0; i < 3; ++i)
        for (j = 0; j < 3; ++j) Sc[i][j] = S[i][j];
    {
        nb_real w[NM];
        for (i = 0; i < 3; ++i) w[i] = v[i];
        solve_vec(Sc, w);
        d2 = dot3(v, w);
    }
    return (d2 <= s->mag_gate_sigma * s->mag_gate_sigma) ? db : NAN;
}

/* _mag_check: 1 when the reading is the reference field (see the Python docstring); c, hm, H
 * then hold the linearisation at the current state, for mag_update, and when *lin, also
 * HP = H P and S = H P H^T + R there; *hxy = hypot(m_n[0], m_n[1]) when it returns 1 */
static int mag_check(nb_kf1_state *st, nb_time t, const nb_real mag[3], nb_real c[3][3], nb_real hm[3],
                     nb_real H[NM][NX], nb_real HP[NM][NX], nb_real S[NM][NM], nb_real *hxy, int *lin) {
    const nb_kf1_tuning *s = &st->s;
    nb_real gb[3], mc[3], mh[3], m_eff[3], Sw[NM][NM], nu[NM], sol[NM];
    nb_real F, nb, lam, sig_tilt, d2, db;
    nb_real *avg = st->mag_avg;
    int qc_ok, inno_ok, i, j;
    *lin = 0;
    if (!time_set(st->t_inno_good)) st->t_inno_good = t; /* a (re)start */
    dcm(st->q, c);
    for (i = 0; i < 3; ++i) gb[i] = c[2][i];
    F = norm3(st->m_n);
    mc[0] = mag[0];
    mc[1] = mag[1];
    mc[2] = mag[2] - st->mag_bias_z;
    if (!(norm3(mc) > NB_R(0.0))) return 0;
    /* the tests read the low-passed field, de-rotated by the gyro into the current tool frame */
    lam = py_min(NB_R(1.0), st->dt / s->mag_test_tc_s);
    if (!finite3(avg)) {
        for (i = 0; i < 3; ++i) avg[i] = mc[i];
    } else {
        avg[2] -= st->mag_bias_z - st->mag_avg_bz; /* carry it to the current axial bias */
        for (i = 0; i < 3; ++i) avg[i] += lam * (mc[i] - avg[i]);
    }
    st->mag_avg_bz = st->mag_bias_z;
    nb = norm3(avg);
    for (i = 0; i < 3; ++i) mh[i] = avg[i] / nb;
    qc_ok = field_qc(st, gb, mh, nb, F, dot3(mh, gb), &sig_tilt);
    mag_model(st, c, hm, H, m_eff, hxy);
    {
        nb_real r2 = s->mag_noise_ut * s->mag_noise_ut, R3[NM];
        R3[0] = R3[1] = R3[2] = r2;
        hph(st->P, H, cols_mag, 5, R3, HP, S);
        for (i = 0; i < 3; ++i)
            for (j = 0; j < 3; ++j) Sw[i][j] = S[i][j];
        *lin = 1;
    }
    for (i = 0; i < 3; ++i) nu[i] = sol[i] = mag[i] - hm[i];
    solve_vec(Sw, sol);
    d2 = dot3(nu, sol);
    inno_ok = d2 <= s->mag_gate_sigma * s->mag_gate_sigma;
    if (!qc_ok) st->t_qc_bad = t;
    if (inno_ok) st->t_inno_good = t;
    if (qc_ok && inno_ok) return !(since(t, st->t_mag_bad) < s->mag_return_s);
    st->t_mag_bad = t;
    if (qc_ok && !(since(t, st->t_qc_bad) < s->mag_reacquire_s) && !(since(t, st->t_inno_good) < s->mag_reacquire_s)) {
        /* QC has passed all along, the innovation failed all along: the heading is lost */
        reacquire_heading(st, mc, m_eff);
        st->t_inno_good = t;
        *lin = 0;
        dcm(st->q, c);
        mag_model(st, c, hm, H, m_eff, hxy);
        return 1;
    }
    db = qc_ok ? NAN : axial_step(st, avg, c, F, s->mag_dip_tol_deg * NB_DEG + NB_R(2.0) * sig_tilt, nu, S, *hxy);
    if (!isfinite(db)) {
        st->t_axial_since = NB_TNAN;
        return 0;
    }
    if (!time_set(st->t_axial_since)) st->t_axial_since = t;
    if (since(t, st->t_axial_since) < s->axial_refit_s) return 0;
    /* the string's magnetisation changed: take the new axial bias, with its prior sigma */
    st->mag_bias_z += db;
    *lin = 0;
    for (i = 0; i < NX; ++i) {
        st->P[6][i] = NB_R(0.0);
        st->P[i][6] = NB_R(0.0);
    }
    st->P[6][6] = s->axial_mag_bias_ut * s->axial_mag_bias_ut;
    st->t_qc_bad = st->t_axial_since = NB_TNAN;
    st->t_inno_good = t;
    st->n_reacquired += 1;
    mag_model(st, c, hm, H, m_eff, hxy); /* the new bias moves the predicted reading */
    return 1;
}

/* _mag_update: fluxgate update of an accepted reading, linearised by mag_check (see the
 * Python docstring) */
static void mag_update(nb_kf1_state *st, const nb_real mag[3], nb_real c[3][3], const nb_real hm[3],
                       nb_real H[NM][NX], nb_real HP[NM][NX], nb_real S[NM][NM], nb_real hxy, int lin) {
    static const nb_real sin_vertical = NB_R(0.052335956242943835); /* sin 3 deg */
    nb_real gb[3], proj[3][3], u2[3] = {NB_R(0.0), NB_R(0.0), NB_R(0.0)};
    nb_real Rd[NM], z[NM], dx[NX], ci, si;
    int i, j, sharpens = st->s.mag_sharpens_inclination != NB_R(0.0);
    /* the gain's projection: identity but in the attitude block (mag_sharpens_inclination
     * off) and the axial bias (not observable) */
    for (i = 0; i < 3; ++i) gb[i] = c[2][i];
    ci = gb[2];
    si = nb_sqrt(py_max(NB_R(1.0) - ci * ci, NB_R(0.0)));
    if (!sharpens) {
        nb_real w = (si >= sin_vertical) ? NB_R(1.0) : (si / sin_vertical) * (si / sin_vertical);
        for (i = 0; i < 3; ++i)
            for (j = 0; j < 3; ++j) proj[i][j] = gb[i] * gb[j];
        if (si > NB_R(1e-9)) {
            u2[0] = (NB_R(0.0) - ci * gb[0]) / si;
            u2[1] = (NB_R(0.0) - ci * gb[1]) / si;
            u2[2] = (NB_R(1.0) - ci * gb[2]) / si;
            for (i = 0; i < 3; ++i)
                for (j = 0; j < 3; ++j) proj[i][j] += w * (u2[i] * u2[j]);
        }
    }
    for (i = 0; i < 3; ++i) {
        Rd[i] = st->s.mag_noise_ut * st->s.mag_noise_ut;
        z[i] = mag[i] - hm[i];
    }
    kalman(st, H, Rd, z, cols_mag, 5, nons_mag, 3, sharpens ? NULL : proj, axial_observable(st, c, hxy), lin ? HP : NULL, S,
           dx);
    if (st->s.mag_sharpens_inclination != NB_R(0.0)) {
        rotate_by(st->q, dx[0], dx[1], dx[2]);
    } else {
        nb_real a = dot3(dx, gb);
        nb_real b = dot3(dx, u2);
        nb_real alpha = (si > NB_R(1e-9)) ? b / si : NB_R(0.0);         /* about the tool axis */
        nb_real beta = (si > NB_R(1e-9)) ? a - b * ci / si : a;   /* about the vertical */
        nb_real e[4], r[4];
        exp_quat(beta * gb[0], beta * gb[1], beta * gb[2], e);
        qmul(st->q, e, r);
        exp_quat(NB_R(0.0), NB_R(0.0), alpha, e);
        qmul(r, e, st->q);
        qnorm(st->q, r);
        for (i = 0; i < 4; ++i) st->q[i] = r[i];
    }
    correct_biases(st, dx);
}

/* _measure: the fluxgates' update if they pass mag_check, then the accelerometers'; the status */
static int measure(nb_kf1_state *st, nb_time t, const nb_real acc[3], const nb_real mag[3], const nb_real acc_raw[3],
                   int use_acc, int use_mag) {
    int status, used;
    if (!st->heading_known) {
        status = (use_mag && acquire_heading(st, t, mag)) ? NB_KF1_OK : NB_KF1_NO_HEADING;
    } else if (use_mag) {
        /* the fluxgates' linearisation is dead before the accelerometers' update (the
         * firmware's stack) */
        nb_real c[3][3], hm[3], H[NM][NX], HP[NM][NX], S[NM][NM];
        nb_real hxy;
        int lin;
        if (mag_check(st, t, mag, c, hm, H, HP, S, &hxy, &lin)) {
            mag_update(st, mag, c, hm, H, HP, S, hxy, lin);
            status = NB_KF1_OK;
        } else {
            st->n_mag_rejected += 1;
            status = NB_KF1_MAG_DISTURBED;
        }
    } else {
        status = -1;
    }
    used = use_acc ? accel_update(st, acc, acc_raw) : 0;
    if (status < 0) status = used ? NB_KF1_OK : NB_KF1_PREDICTED;
    return status;
}

void nb_kf1_reopen(nb_kf1_state *st) {
    nb_real a, sb;
    int i;
    if (!st->aligned) return;
    /* heading and toolface only: the rotations about the vertical and about the tool axis */
    a = st->s.reopen_deg * NB_DEG;
    open_heading_toolface(st, a * a);
    a = st->s.gyro_bias_dps * NB_DEG;
    sb = a * a;
    for (i = 3; i < 6; ++i) st->P[i][i] = py_max(st->P[i][i], sb);
    /* the axial bias learnt on the old readings is no better than its prior, and the
     * disturbance tests start afresh on the new ones */
    st->P[6][6] = py_max(st->P[6][6], st->s.axial_mag_bias_ut * st->s.axial_mag_bias_ut);
    st->mag_avg[0] = st->mag_avg[1] = st->mag_avg[2] = NAN;
    st->t_mag_bad = st->t_qc_bad = st->t_inno_good = st->t_axial_since = NB_TNAN;
}

int nb_kf1_update(nb_kf1_state *st, nb_time t, const nb_real gyr[3], const nb_real acc[3],
                  const nb_real mag_read[3], const nb_real acc_raw[3], int gap, int mag_trusted) {
    nb_real dt = time_set(st->t_prev) ? since(t, st->t_prev) : NB_R(0.0);
    nb_real w[3], mag_on_time[3];
    const nb_real *mag = mag_read;
    int gyro_ok;
    st->t_prev = t;
    st->dt = (dt > 0) ? dt : NB_R(1e-3);
    gyro_ok = mean_rate(st, gyr, w);
    if (st->s.mag_delay_s != 0) {
        on_time(st, mag_read, w, mag_on_time);
        mag = mag_on_time;
    }
    if (!st->aligned) {
        if (!time_set(st->t0)) {
            st->t0 = t;
            st->t_first = t;
        }
        if (!mag_trusted && since(t, st->t_first) < st->s.align_wait_s) {
            /* the fluxgates await their correction: the field's average starts again (on
             * corrected readings only), the accelerometers still count (within align_max_s,
             * so that the gyro's drift over the window stays bounded) */
            static const nb_real none[3] = {NAN, NAN, NAN};
            if (since(t, st->t0) > st->s.align_max_s) {
                st->t0 = t;
                reset_alignment(st);
            }
            reset_field_average(st);
            accumulate_alignment(st, w, dt, acc, none, acc_raw);
            st->status = NB_KF1_WARM_UP;
            return 0;
        }
        accumulate_alignment(st, w, dt, acc, mag, acc_raw);
        if (since(t, st->t0) >= st->s.align_s && st->n_align >= 3 && st->n_ga >= 3 &&
            (since(t, st->t0) >= st->s.align_max_s || align_sigma(st, align_spread(st)) <= st->s.align_target_deg * NB_DEG)) {
            st->status = finish_alignment(st, t);
            return 1;
        }
        /* gravity alone: the whole align_max_s of averaging (no fluxgate pins the attitude) */
        if (st->n_align < 3 && st->n_ga >= 3 && since(t, st->t_first) >= st->s.align_wait_s &&
            since(t, st->t0) >= st->s.align_max_s) {
            st->status = finish_gravity_alignment(st);
            return 1;
        }
        st->status = NB_KF1_WARM_UP;
        return 0;
    }
    propagate(st, w, dt, gyro_ok, gap);
    if ((gap || !gyro_ok) && finite3(mag)) rephase(st, mag);
    st->status = measure(st, t, acc, mag, acc_raw, finite3(acc), finite3(mag));
    return 1;
}

void nb_kf1_attitude_covariance(const nb_kf1_state *st, nb_real p3[9]) {
    int i, j;
    for (i = 0; i < 3; ++i)
        for (j = 0; j < 3; ++j) p3[3 * i + j] = st->P[i][j];
}

/* ------------------------------------------------------------------ readers */
void nb_kf1_unbiased_rate(const nb_kf1_state *st, const nb_real gyr[3], nb_real out[3]) {
    int i;
    for (i = 0; i < 3; ++i) out[i] = gyr[i] - st->bias[i];
}

int nb_kf1_aligned(const nb_kf1_state *st) { return st->aligned != 0; }
int nb_kf1_status(const nb_kf1_state *st) { return st->status; }
void nb_kf1_get_q(const nb_kf1_state *st, nb_real q[4]) {
    int i;
    for (i = 0; i < 4; ++i) q[i] = st->q[i];
}
void nb_kf1_get_P(const nb_kf1_state *st, nb_real P[NB_KF1_NX * NB_KF1_NX]) {
    int i, j;
    for (i = 0; i < NX; ++i)
        for (j = 0; j < NX; ++j) P[i * NX + j] = st->P[i][j];
}
void nb_kf1_get_vib(const nb_kf1_state *st, nb_real vib[3]) {
    int i;
    for (i = 0; i < 3; ++i) vib[i] = st->vib[i];
}
