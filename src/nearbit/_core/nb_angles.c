/*
 * nb_angles.c: the angles, their sigma, M7 toolface and the direct method (see nb_angles.h).
 *
 * Each function follows the Python function named in its comment in numpy's order of
 * operations (left to right sums, the einsum of J P J^T summed j-major then k, (a b) c
 * products, means over the sigma points as sequential sums divided by 6), so the double build
 * agrees with the reference to rounding. np.mod, np.maximum (NaN-propagating) and np.fmax
 * (NaN-ignoring) are kept apart on purpose. No heap, no static mutable data.
 */
#include "nb_angles.h"

#define NB_DEG (NB_PI / NB_R(180.0))          /* np.radians: x * (pi / 180) */
#define NB_RAD2DEG (NB_R(180.0) / NB_PI)      /* np.degrees: x * (180 / pi) */

/* ------------------------------------------------------------------ scalar helpers */
/* np.maximum: NaN-propagating */
static nb_real np_maximum(nb_real a, nb_real b) {
    if (isnan(a)) return a;
    if (isnan(b)) return b;
    return (a >= b) ? a : b;
}

/* np.fmax: NaN-ignoring (the first unless the second is larger or the first NaN) */
static nb_real np_fmax(nb_real a, nb_real b) {
    if (isnan(b)) return a;
    if (isnan(a)) return b;
    return (a >= b) ? a : b;
}

/* np.clip(x, -1, 1) (NaN stays NaN) */
static nb_real clip1(nb_real x) {
    if (isnan(x)) return x;
    if (x < NB_R(-1.0)) return NB_R(-1.0);
    if (x > NB_R(1.0)) return NB_R(1.0);
    return x;
}

/* numpy's npy_divmod remainder: fmod, moved to the sign of b; +0 with the sign of b.
 * For b > 0 and a in [-2b, 2b) (every angle wrapped here) without the fmod call, with the
 * same bits: fmod is exact, and there it is a, a - b or a + b, each exact (Sterbenz), so the
 * result is a, a - b, a + b or (a + b) + b exactly as the general path rounds it. */
nb_real nb_mod(nb_real a, nb_real b) {
    nb_real m;
    if (b > NB_R(0.0)) {
        if (a >= NB_R(0.0)) {
            if (a < b) return a == NB_R(0.0) ? NB_R(0.0) : a;
            if (a < NB_R(2.0) * b) return a - b; /* a == b: +0 */
        } else if (a >= -b) {
            return a + b; /* a == -b: +0 */
        } else if (a >= NB_R(-2.0) * b) {
            return (a + b) + b; /* a == -2b: +0 */
        }
    }
    m = nb_fmod(a, b);
    if (b == NB_R(0.0)) return m;
    if (m != NB_R(0.0)) {
        if ((b < NB_R(0.0)) != (m < NB_R(0.0))) m += b;
    } else {
        m = (b < NB_R(0.0)) ? NB_R(-0.0) : NB_R(0.0);
    }
    return m;
}

/* formulas.wrap_2pi */
nb_real nb_wrap_2pi(nb_real a) {
    nb_real out = nb_mod(a, NB_TWO_PI);
    return (out >= NB_TWO_PI) ? NB_R(0.0) : out;
}

/* the signed difference of the Jacobian and the sigma points: mod(d + pi, 2 pi) - pi */
static nb_real wrap_diff(nb_real d) { return nb_mod(d + NB_PI, NB_R(2.0) * NB_PI) - NB_PI; }

/* ------------------------------------------------------------------ rotations */
/* rotations.quat_multiply */
void nb_quat_multiply(const nb_real p[4], const nb_real q[4], nb_real out[4]) {
    nb_real p0 = p[0], p1 = p[1], p2 = p[2], p3 = p[3];
    nb_real q0 = q[0], q1 = q[1], q2 = q[2], q3 = q[3];
    out[0] = p0 * q0 - p1 * q1 - p2 * q2 - p3 * q3;
    out[1] = p0 * q1 + p1 * q0 + p2 * q3 - p3 * q2;
    out[2] = p0 * q2 - p1 * q3 + p2 * q0 + p3 * q1;
    out[3] = p0 * q3 + p1 * q2 - p2 * q1 + p3 * q0;
}

/* rotations.dcm_from_quat */
void nb_dcm_from_quat(const nb_real q[4], nb_real c[9]) {
    nb_real q0 = q[0], q1 = q[1], q2 = q[2], q3 = q[3];
    c[0] = q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3;
    c[1] = NB_R(2.0) * (q1 * q2 - q0 * q3);
    c[2] = NB_R(2.0) * (q1 * q3 + q0 * q2);
    c[3] = NB_R(2.0) * (q1 * q2 + q0 * q3);
    c[4] = q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3;
    c[5] = NB_R(2.0) * (q2 * q3 - q0 * q1);
    c[6] = NB_R(2.0) * (q1 * q3 - q0 * q2);
    c[7] = NB_R(2.0) * (q2 * q3 + q0 * q1);
    c[8] = q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3;
}

/* rotations.quat_from_rotvec: angle = |rv| (np.linalg.norm: ((x^2 + y^2) + z^2)), half the
 * angle's cosine, k rv with k = sin(angle/2)/angle, or 0.5 - angle^2/48 below 1e-4 rad */
void nb_quat_from_rotvec(const nb_real rv[3], nb_real q[4]) {
    nb_real angle = nb_sqrt(rv[0] * rv[0] + rv[1] * rv[1] + rv[2] * rv[2]);
    nb_real half = NB_R(0.5) * angle;
    nb_real k;
    if (angle < NB_R(1e-4))
        k = NB_R(0.5) - angle * angle / NB_R(48.0);
    else
        k = nb_sin(half) / angle;
    q[0] = nb_cos(half);
    q[1] = k * rv[0];
    q[2] = k * rv[1];
    q[3] = k * rv[2];
}

/* rotations.angles_from_dcm: I = atan2(hypot(C02, C12), C22) (full precision near vertical) */
void nb_angles_from_dcm(const nb_real c[9], nb_real *inc, nb_real *azi, nb_real *gtf) {
    *inc = nb_atan2(nb_hypot(c[2], c[5]), c[8]);
    *azi = nb_wrap_2pi(nb_atan2(c[5], c[2]));
    *gtf = nb_wrap_2pi(nb_atan2(-c[6], -c[7]));
}

/* rotations.angles_from_quat */
void nb_angles_from_quat(const nb_real q[4], nb_real *inc, nb_real *azi, nb_real *gtf) {
    nb_real c[9];
    nb_dcm_from_quat(q, c);
    nb_angles_from_dcm(c, inc, azi, gtf);
}

/* hm = C_bn^T m_n (einsum "nji,j->ni": ((C0i m0 + C1i m1) + C2i m2)) */
static void field_tool(const nb_real c[9], const nb_real m_n[3], nb_real hm[3]) {
    int i;
    for (i = 0; i < 3; ++i) hm[i] = c[i] * m_n[0] + c[3 + i] * m_n[1] + c[6 + i] * m_n[2];
}

/* ------------------------------------------------------------------ formulas */
/* formulas.toolface_offset */
nb_real nb_toolface_offset(nb_real inc, nb_real azi_mag, nb_real dip) {
    return nb_wrap_2pi(nb_atan2(-nb_sin(azi_mag), nb_cos(inc) * nb_cos(azi_mag) - nb_tan(dip) * nb_sin(inc)));
}

/* formulas.survey_angles (inclination, magnetic_azimuth, gravity_toolface, magnetic_toolface,
 * total_gravity, total_field, dip_angle) */
void nb_survey_angles(const nb_real g[3], const nb_real b[3], nb_survey *out) {
    nb_real gx = g[0], gy = g[1], gz = g[2], bx = b[0], by = b[1], bz = b[2];
    nb_real gt = nb_sqrt(gx * gx + gy * gy + gz * gz);
    nb_real bt = nb_sqrt(bx * bx + by * by + bz * bz);
    nb_real num = (gx * by - gy * bx) * gt;
    nb_real den = bz * (gx * gx + gy * gy) - gz * (gx * bx + gy * by);
    nb_real gb = gx * bx + gy * by + gz * bz;
    out->inc = nb_atan2(nb_hypot(gx, gy), gz);
    out->azi_mag = nb_wrap_2pi(nb_atan2(num, den));
    out->gtf = nb_wrap_2pi(nb_atan2(-gx, -gy));
    out->mtf = nb_wrap_2pi(nb_atan2(bx, by));
    out->gtotal = gt;
    out->btotal = bt;
    out->dip = nb_asin(clip1(gb / (gt * bt)));
}

/* ------------------------------------------------------------------ KF1's angles */
/* angle_sigmas' ang(): (inc, azi, gtf, atan2(hm0, hm1)), the last not wrapped */
static void ang(const nb_real q[4], const nb_real m_n[3], nb_real out[4]) {
    nb_real c[9], hm[3];
    nb_dcm_from_quat(q, c);
    nb_angles_from_dcm(c, &out[0], &out[1], &out[2]);
    field_tool(c, m_n, hm);
    out[3] = nb_atan2(hm[0], hm[1]);
}

/* PaperPipeline._finish: inc1, azi1, gtf1, mtf1 */
void nb_attitude_angles(const nb_real q[4], const nb_real m_n[3], nb_real out[4]) {
    ang(q, m_n, out);
    out[3] = nb_mod(out[3], NB_TWO_PI);
}

/* ang(q (x) dq) - base, the three angles wrapped to [-pi, pi) (dq = Exp(rv)) */
static void deviation(const nb_real q[4], const nb_real dq[4], const nb_real m_n[3], const nb_real base[4],
                      nb_real d[4]) {
    nb_real qx[4], a[4];
    int i;
    nb_quat_multiply(q, dq, qx);
    ang(qx, m_n, a);
    d[0] = a[0] - base[0];
    for (i = 1; i < 4; ++i) d[i] = wrap_diff(a[i] - base[i]);
}

/* one Jacobi rotation annihilating a[p][q] (Numerical Recipes' jacobi) */
static void jacobi_rotate(nb_real a[3][3], nb_real v[3][3], int p, int q, int skip_small) {
    nb_real apq = a[p][q], g, h, t, theta, c, s, tau, hh, gg;
    int r, k;
    if (apq == NB_R(0.0)) return;
    g = NB_R(100.0) * nb_fabs(apq);
    if (skip_small && nb_fabs(a[p][p]) + g == nb_fabs(a[p][p]) && nb_fabs(a[q][q]) + g == nb_fabs(a[q][q])) {
        a[p][q] = a[q][p] = NB_R(0.0);
        return;
    }
    h = a[q][q] - a[p][p];
    if (nb_fabs(h) + g == nb_fabs(h)) {
        t = apq / h;
    } else {
        theta = NB_R(0.5) * h / apq;
        t = NB_R(1.0) / (nb_fabs(theta) + nb_sqrt(NB_R(1.0) + theta * theta));
        if (theta < NB_R(0.0)) t = -t;
    }
    c = NB_R(1.0) / nb_sqrt(NB_R(1.0) + t * t);
    s = t * c;
    tau = s / (NB_R(1.0) + c);
    h = t * apq;
    a[p][p] -= h;
    a[q][q] += h;
    a[p][q] = a[q][p] = NB_R(0.0);
    r = 3 - p - q; /* the third index */
    gg = a[r][p];
    hh = a[r][q];
    a[r][p] = a[p][r] = gg - s * (hh + gg * tau);
    a[r][q] = a[q][r] = hh + s * (gg - hh * tau);
    for (k = 0; k < 3; ++k) {
        gg = v[k][p];
        hh = v[k][q];
        v[k][p] = gg - s * (hh + gg * tau);
        v[k][q] = hh + s * (gg - hh * tau);
    }
}

#define NB_JACOBI_MAX_SWEEPS 50

int nb_eigh3(const nb_real a_in[9], nb_real w[3], nb_real v_out[9]) {
    nb_real a[3][3], v[3][3], t;
    int i, j, sweep, conv = -1;
    for (i = 0; i < 3; ++i)
        for (j = 0; j < 3; ++j) {
            a[i][j] = (j >= i) ? a_in[3 * i + j] : a_in[3 * j + i];
            v[i][j] = (i == j) ? NB_R(1.0) : NB_R(0.0);
        }
    for (sweep = 0; sweep < NB_JACOBI_MAX_SWEEPS; ++sweep) {
        nb_real off = nb_fabs(a[0][1]) + nb_fabs(a[0][2]) + nb_fabs(a[1][2]);
        if (off == NB_R(0.0)) {
            conv = sweep;
            break;
        }
        if (!nb_isfinite(off)) break;
        jacobi_rotate(a, v, 0, 1, sweep > 3);
        jacobi_rotate(a, v, 0, 2, sweep > 3);
        jacobi_rotate(a, v, 1, 2, sweep > 3);
    }
    if (conv < 0 || !(nb_isfinite(a[0][0]) && nb_isfinite(a[1][1]) && nb_isfinite(a[2][2]))) {
        for (i = 0; i < 3; ++i) w[i] = NB_NAN;
        for (i = 0; i < 9; ++i) v_out[i] = NB_NAN;
        return -1;
    }
    for (i = 0; i < 3; ++i) w[i] = a[i][i];
    /* ascending, as LAPACK's (insertion sort of the three pairs) */
    for (i = 1; i < 3; ++i)
        for (j = i; j > 0 && w[j - 1] > w[j]; --j) {
            int k;
            t = w[j];
            w[j] = w[j - 1];
            w[j - 1] = t;
            for (k = 0; k < 3; ++k) {
                t = v[k][j];
                v[k][j] = v[k][j - 1];
                v[k][j - 1] = t;
            }
        }
    for (i = 0; i < 3; ++i)
        for (j = 0; j < 3; ++j) v_out[3 * i + j] = v[i][j];
    return conv;
}

/* kf1._angle_jacobian: d(I, A, GTF, MTF)/d dtheta (q (x) Exp(dtheta)) in closed form, from the
 * vertical g = C^T e_D (row 2 of C) and the field hm = C^T m_n in the tool frame:
 * J_I = (n1, -n0, 0), J_A = (n0, n1, 0) / sin I, J_GTF = (-n0 cot I, -n1 cot I, 1),
 * J_MTF = (-m0 h2 / r, -m1 h2 / r, 1), n = (g0, g1) / rho, m = (h0, h1) / r; the sines held at
 * NB_ANGLE_SIN_MIN, and exactly on a singular point n (m) the unit vector of the reported GTF
 * (MTF). */
static void angle_jacobian(const nb_real c[9], const nb_real m_n[3], nb_real jac[4][3]) {
    nb_real g0 = c[6], g1 = c[7], g2 = c[8], hm[3], h0, h1, h2, rho, r, ng, nh, n0, n1, m0, m1, k_azi, k_gtf, k_mtf;
    field_tool(c, m_n, hm);
    h0 = hm[0];
    h1 = hm[1];
    h2 = hm[2];
    rho = nb_hypot(g0, g1);
    r = nb_hypot(h0, h1);
    ng = nb_sqrt(g0 * g0 + g1 * g1 + g2 * g2);
    nh = nb_sqrt(h0 * h0 + h1 * h1 + h2 * h2);
    if (rho == NB_R(0.0)) { /* GTF: (-g0, -g1) = rho (sin T, cos T) */
        nb_real t = nb_atan2(-g0, -g1);
        n0 = -nb_sin(t);
        n1 = -nb_cos(t);
    } else {
        n0 = g0 / rho;
        n1 = g1 / rho;
    }
    if (r == NB_R(0.0)) { /* MTF: (h0, h1) = r (sin M, cos M) */
        nb_real t = nb_atan2(h0, h1);
        m0 = nb_sin(t);
        m1 = nb_cos(t);
    } else {
        m0 = h0 / r;
        m1 = h1 / r;
    }
    k_azi = ng / np_maximum(rho, NB_ANGLE_SIN_MIN * ng);
    k_gtf = -g2 / np_maximum(rho, NB_ANGLE_SIN_MIN * ng);
    k_mtf = -h2 / np_maximum(r, NB_ANGLE_SIN_MIN * nh);
    jac[0][0] = n1;
    jac[0][1] = -n0;
    jac[0][2] = NB_R(0.0);
    jac[1][0] = n0 * k_azi;
    jac[1][1] = n1 * k_azi;
    jac[1][2] = NB_R(0.0);
    jac[2][0] = n0 * k_gtf;
    jac[2][1] = n1 * k_gtf;
    jac[2][2] = NB_R(1.0);
    jac[3][0] = m0 * k_mtf;
    jac[3][1] = m1 * k_mtf;
    jac[3][2] = NB_R(1.0);
}

int nb_chol3(const nb_real a[9], nb_real l[9]) {
    int i, j, k;
    for (i = 0; i < 9; ++i) l[i] = NB_R(0.0);
    for (j = 0; j < 3; ++j) {
        nb_real d = a[3 * j + j];
        for (k = 0; k < j; ++k) d -= l[3 * j + k] * l[3 * j + k];
        if (!(d > NB_R(0.0))) { /* LAPACK's potrf test: not positive, or NaN */
            for (i = 0; i < 9; ++i) l[i] = NB_NAN;
            return -1;
        }
        d = nb_sqrt(d);
        l[3 * j + j] = d;
        for (i = j + 1; i < 3; ++i) {
            nb_real s = a[3 * i + j];
            for (k = 0; k < j; ++k) s -= l[3 * i + k] * l[3 * j + k];
            l[3 * i + j] = s / d;
        }
    }
    return 0;
}

/* kf1._ut_sqrt for one symmetric s: the Cholesky factor of s + jitter trace(s) I, else
 * sqrt(max(lambda, 0)) v (NaN for a non-finite s) */
static void ut_sqrt(const nb_real s[9], nb_real l[9]) {
    nb_real sj[9], w[3], v[9], jit = NB_CHOL_JITTER * (s[0] + s[4] + s[8]);
    int i, j;
    for (i = 0; i < 9; ++i) sj[i] = s[i];
    for (i = 0; i < 3; ++i) sj[4 * i] = s[4 * i] + jit;
    if (nb_chol3(sj, l) == 0) return;
    for (i = 0; i < 9; ++i)
        if (!nb_isfinite(s[i])) {
            for (j = 0; j < 9; ++j) l[j] = NB_NAN;
            return;
        }
    nb_eigh3(s, w, v);
    for (j = 0; j < 3; ++j) {
        nb_real len = nb_sqrt(np_maximum(w[j], NB_R(0.0)));
        for (i = 0; i < 3; ++i) l[3 * i + j] = v[3 * i + j] * len;
    }
}

/* kf1.angle_sigmas for one row (eps: unused, kept for the callers) */
void nb_angle_sigmas(const nb_real q[4], const nb_real P[9], const nb_real m_n[3], nb_real eps,
                     nb_real tilt_floor_rad, nb_real heading_floor_rad, nb_real sig[4]) {
    nb_real pp[3][3], c[9], jac[4][3], var[4], rv[3], var_inc_jac;
    int i, j, k;
    (void)eps;
    if (!(nb_isfinite(q[0]) && nb_isfinite(q[1]) && nb_isfinite(q[2]) && nb_isfinite(q[3]))) {
        for (i = 0; i < 4; ++i) sig[i] = NB_NAN;
        return;
    }
    for (i = 0; i < 3; ++i)
        for (j = 0; j < 3; ++j) pp[i][j] = P[3 * i + j];
    nb_dcm_from_quat(q, c);
    if (tilt_floor_rad > NB_R(0.0) || heading_floor_rad > NB_R(0.0)) {
        /* kf1._tilt_floor_shape: pp + tilt^2 (e1 e1^T + r r^T), gb the vertical in the tool
         * frame (row 2 of C_bn), h the field there, e1 = gb x h / |gb x h|, r = h / |gb x h|
         * (a pure tilt, I - gb gb^T, without a field); then kf1._heading_floor:
         * + (heading^2 / |gb x h|^2) gb gb^T (none without a field) */
        nb_real tf2 = tilt_floor_rad * tilt_floor_rad, h[3], e1[3], r[3], hn, cd, hf2;
        for (i = 0; i < 3; ++i) h[i] = (c[i] * m_n[0] + c[3 + i] * m_n[1]) + c[6 + i] * m_n[2];
        hn = nb_sqrt((h[0] * h[0] + h[1] * h[1]) + h[2] * h[2]);
        if (hn > NB_R(0.0)) {
            for (i = 0; i < 3; ++i) h[i] = h[i] / hn;
            e1[0] = c[7] * h[2] - c[8] * h[1];
            e1[1] = c[8] * h[0] - c[6] * h[2];
            e1[2] = c[6] * h[1] - c[7] * h[0];
            cd = np_maximum(nb_sqrt((e1[0] * e1[0] + e1[1] * e1[1]) + e1[2] * e1[2]), NB_TILT_FLOOR_MIN_COS_DIP);
            for (i = 0; i < 3; ++i) {
                e1[i] = e1[i] / cd;
                r[i] = h[i] / cd;
            }
            hf2 = (heading_floor_rad * heading_floor_rad) / (cd * cd);
            for (i = 0; i < 3; ++i)
                for (j = 0; j < 3; ++j) {
                    if (tilt_floor_rad > NB_R(0.0)) pp[i][j] = pp[i][j] + tf2 * (e1[i] * e1[j] + r[i] * r[j]);
                    if (heading_floor_rad > NB_R(0.0)) pp[i][j] = pp[i][j] + hf2 * (c[6 + i] * c[6 + j]);
                }
        } else if (tilt_floor_rad > NB_R(0.0)) {
            for (i = 0; i < 3; ++i)
                for (j = 0; j < 3; ++j)
                    pp[i][j] = pp[i][j] + tf2 * (((i == j) ? NB_R(1.0) : NB_R(0.0)) - c[6 + i] * c[6 + j]);
        }
    }
    /* the local (Jacobian) sigma */
    angle_jacobian(c, m_n, jac);
    for (i = 0; i < 4; ++i) {
        nb_real acc = NB_R(0.0);
        for (j = 0; j < 3; ++j)
            for (k = 0; k < 3; ++k) acc += (jac[i][j] * pp[j][k]) * jac[i][k];
        var[i] = acc;
    }
    var_inc_jac = var[0];
    /* the sigma points where the attitude is uncertain enough for curvature to count */
    if (pp[0][0] + pp[1][1] + pp[2][2] > NB_UT_MIN_TRACE_RAD2) {
        nb_real sym[9], l[9], base[4], dev[6][4], sqrt3 = nb_sqrt(NB_R(3.0));
        for (i = 0; i < 3; ++i)
            for (j = 0; j < 3; ++j) sym[3 * i + j] = NB_R(0.5) * (pp[i][j] + pp[j][i]);
        ut_sqrt(sym, l);
        ang(q, m_n, base);
        for (j = 0; j < 3; ++j) {
            /* Exp(rv) and Exp(-rv): the same angle, sine and cosine, the vector part negated
             * (k (-rv) = -(k rv) exactly), so one exponential gives both, bit for bit */
            nb_real dq[4];
            for (k = 0; k < 3; ++k) rv[k] = sqrt3 * l[3 * k + j];
            nb_quat_from_rotvec(rv, dq);
            deviation(q, dq, m_n, base, dev[2 * j]);
            for (k = 1; k < 4; ++k) dq[k] = -dq[k];
            deviation(q, dq, m_n, base, dev[2 * j + 1]);
        }
        /* the mean square about the estimate (see Python) */
        for (i = 0; i < 4; ++i) {
            nb_real s2 = dev[0][i] * dev[0][i];
            for (k = 1; k < 6; ++k) s2 += dev[k][i] * dev[k][i];
            var[i] = np_maximum(var[i], s2 / NB_R(6.0));
        }
    } else {
        /* where the sigma points are not taken: kf1._inclination_second_order_var,
         * J P J^T + 2 tr(M P M P) + tr(M P)^2, capped at tr P - g^T P g;
         * M = (cos I/(2s)) I - (e2 g^T + g e2^T)/(4s) - (cos I/(2s^3)) v v^T, v = (g1, -g0, 0),
         * g = row 2 of C; only where 6.75 tr(P)^2 >= 1e-3 s^2 J P J^T */
        const nb_real g[3] = {c[6], c[7], c[8]};
        const nb_real s2 = np_maximum(g[0] * g[0] + g[1] * g[1], NB_ANGLE_SIN_MIN * NB_ANGLE_SIN_MIN);
        const nb_real t = (pp[0][0] + pp[1][1]) + pp[2][2];
        if (NB_R(6.75) * (t * t) >= NB_R(1e-3) * (s2 * var_inc_jac)) {
            const nb_real s = nb_sqrt(s2);
            const nb_real a = g[2] / (NB_R(2.0) * s), b = g[2] / (NB_R(2.0) * ((s * s) * s));
            const nb_real v[3] = {g[1], -g[0], NB_R(0.0)};
            nb_real m[3][3], mp[3][3], tr, tr2, var2, cap, pg;
            for (i = 0; i < 3; ++i)
                for (j = 0; j < 3; ++j) m[i][j] = (i == j) ? a : NB_R(0.0);
            for (j = 0; j < 3; ++j) m[2][j] = m[2][j] - g[j] / (NB_R(4.0) * s);
            for (i = 0; i < 3; ++i) m[i][2] = m[i][2] - g[i] / (NB_R(4.0) * s);
            for (i = 0; i < 3; ++i)
                for (j = 0; j < 3; ++j) m[i][j] = m[i][j] - (b * v[i]) * v[j];
            for (i = 0; i < 3; ++i)
                for (j = 0; j < 3; ++j) mp[i][j] = (m[i][0] * pp[0][j] + m[i][1] * pp[1][j]) + m[i][2] * pp[2][j];
            tr = (mp[0][0] + mp[1][1]) + mp[2][2];
            tr2 = NB_R(0.0);
            for (i = 0; i < 3; ++i)
                for (j = 0; j < 3; ++j) tr2 += mp[i][j] * mp[j][i];
            var2 = (var_inc_jac + NB_R(2.0) * tr2) + tr * tr;
            pg = NB_R(0.0);
            for (i = 0; i < 3; ++i)
                for (j = 0; j < 3; ++j) pg += (g[i] * pp[i][j]) * g[j];
            cap = t - pg;
            var[0] = np_maximum(var[0], var2 < cap ? var2 : cap);
        }
    }
    {
        /* kf1._vertical_length_var: near vertical inclination is the length of the vertical's
         * tool-frame x/y part g_xy (g = row 2 of C), whose error is at most its vector's:
         * tr(J P J^T) with J = [(0, -g2, g1), (g2, 0, -g0)] (a turn about the vertical leaves
         * it), tapered from the vertical to nothing at NB_VERTICAL_SIGMAS of it */
        const nb_real g0 = c[6], g1 = c[7], g2 = c[8];
        const nb_real var_h = (((g2 * g2) * pp[1][1] - NB_R(2.0) * (g2 * g1) * pp[1][2]) + (g1 * g1) * pp[2][2]) +
                              (((g2 * g2) * pp[0][0] - NB_R(2.0) * (g2 * g0) * pp[0][2]) + (g0 * g0) * pp[2][2]);
        const nb_real length2 = g0 * g0 + g1 * g1;
        nb_real taper = NB_R(0.0);
        /* farther than NB_VERTICAL_SIGMAS of vertical (most rows): no roots, the taper is 0 */
        if (NB_VERTICAL_SIGMAS * NB_VERTICAL_SIGMAS * var_h > length2)
            taper = NB_R(1.0) - nb_sqrt(length2) / (NB_VERTICAL_SIGMAS * nb_sqrt(var_h));
        taper = taper > NB_R(1.0) ? NB_R(1.0) : taper;
        var[0] = np_maximum(var[0], var_h * taper);
    }
    for (i = 0; i < 4; ++i) sig[i] = nb_sqrt(np_maximum(var[i], NB_R(0.0)));
}

/* ------------------------------------------------------------------ M7 */
/* toolface.near_vertical */
int nb_near_vertical(nb_real inc, nb_real inc_sigma, nb_real vertical_inc_rad) {
    nb_real lim = np_fmax(vertical_inc_rad, NB_VERTICAL_SIGMAS * inc_sigma);
    return inc < lim;
}

/* toolface.along_field (cos_along = cos(radians(along_field_deg))) */
int nb_along_field(nb_real inc, nb_real azi_mag, nb_real dip, nb_real cos_along) {
    nb_real c = nb_sin(inc) * nb_cos(azi_mag) * nb_cos(dip) + nb_cos(inc) * nb_sin(dip);
    return nb_fabs(c) > cos_along;
}

void nb_toolface_init(nb_toolface_state *st, const nb_toolface_settings *settings, nb_real dip_deg) {
    static const nb_toolface_settings defaults = NB_TOOLFACE_SETTINGS_DEFAULT;
    st->s = settings ? *settings : defaults;
    st->dip = dip_deg * NB_DEG;
    st->sin_dip = nb_sin(st->dip);
    st->cos_dip = nb_cos(st->dip);
    st->tan_dip = nb_tan(st->dip);
    st->vertical_inc = st->s.vertical_inc_deg * NB_DEG;
    st->cos_along = nb_cos(st->s.along_field_deg * NB_DEG);
}

/* toolface.dynamic_toolface for one row (the trigonometry of the dip taken once at init: the
 * same numbers) */
void nb_toolface_update(const nb_toolface_state *st, nb_real inc, nb_real azi_mag, nb_real mtf,
                        nb_real gtf_fallback, nb_real inc_sigma, nb_real *gtf, int *vertical, int *along) {
    nb_real si = nb_sin(inc), ci = nb_cos(inc), sa = nb_sin(azi_mag), ca = nb_cos(azi_mag);
    nb_real delta = nb_wrap_2pi(nb_atan2(-sa, ci * ca - st->tan_dip * si));
    nb_real g = nb_wrap_2pi(mtf + delta);
    int al = nb_fabs(si * ca * st->cos_dip + ci * st->sin_dip) > st->cos_along;
    int ve = nb_near_vertical(inc, inc_sigma, st->vertical_inc);
    if (al) g = gtf_fallback;
    if (ve) g = NB_NAN;
    *gtf = g;
    if (vertical) *vertical = ve;
    if (along) *along = al;
}

/* ------------------------------------------------------------------ the direct method */
void nb_direct_init(nb_direct_state *st, const nb_direct_settings *settings, nb_real declination_deg,
                    nb_real gravity, nb_real total_ut, nb_real dip_deg) {
    static const nb_direct_settings defaults = NB_DIRECT_SETTINGS_DEFAULT;
    st->s = settings ? *settings : defaults;
    st->declination = declination_deg * NB_DEG;
    st->gravity = gravity;
    st->total_ut = total_ut;
    st->dip_deg = dip_deg;
    st->dip = dip_deg * NB_DEG;
    st->vertical_inc = st->s.vertical_inc_deg * NB_DEG;
    st->cos_along = nb_cos(st->s.along_field_deg * NB_DEG);
    st->gravity_tol = st->s.gravity_mg * (NB_G_STANDARD * NB_R(1e-3));
}

/* DirectSurvey.angles */
static void direct_angles(const nb_direct_state *st, const nb_survey *s, nb_real out[4]) {
    out[0] = s->inc;
    out[1] = nb_mod(s->azi_mag + st->declination, NB_R(2.0) * NB_PI);
    out[2] = s->gtf;
    out[3] = s->mtf;
}

void nb_direct_angles(const nb_direct_state *st, const nb_real acc[3], const nb_real mag[3], nb_real out[4]) {
    nb_survey s;
    nb_survey_angles(acc, mag, &s);
    direct_angles(st, &s, out);
}

/* process_direct for one row */
unsigned nb_direct_row(const nb_direct_state *st, const nb_real acc[3], const nb_real mag[3],
                       const nb_real gyr[3], int unusable, nb_real out[4]) {
    nb_survey s;
    unsigned why = 0u;
    int vertical, along, at_rest, is_static, i;
    if (unusable) {
        for (i = 0; i < 4; ++i) out[i] = NB_NAN;
        return NB_DIRECT_UNUSABLE;
    }
    nb_survey_angles(acc, mag, &s);
    direct_angles(st, &s, out);
    vertical = s.inc < st->vertical_inc;
    along = nb_along_field(s.inc, s.azi_mag, st->dip, st->cos_along);
    at_rest = nb_fabs(gyr[0]) < st->s.rest_rate_rad_s && nb_fabs(gyr[1]) < st->s.rest_rate_rad_s &&
              nb_fabs(gyr[2]) < st->s.rest_rate_rad_s; /* NaN: not shown at rest */
    is_static = nb_fabs(s.gtotal - st->gravity) <= st->gravity_tol &&
                nb_fabs(s.btotal - st->total_ut) * NB_R(1000.0) <= st->s.total_field_nt &&
                nb_fabs(s.dip * NB_RAD2DEG - st->dip_deg) <= st->s.dip_deg;
    if (vertical) {
        out[1] = NB_NAN;
        out[2] = NB_NAN;
        why |= NB_DIRECT_NEAR_VERTICAL;
    }
    if (along) {
        out[3] = NB_NAN;
        why |= NB_DIRECT_ALONG_FIELD;
    }
    if (!at_rest) why |= NB_DIRECT_NOT_AT_REST;
    if (!is_static) why |= NB_DIRECT_QC_FAIL;
    return why;
}
