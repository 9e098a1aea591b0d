/*
 * nb_kf3.c: KF3, the trajectory UKF (TrajectoryUKF, seed eq. 18-24), and the station driver
 * (StationDriver) in plain C99; see nb_kf3.h. The Python reference is
 * nearbit/fusion/kf3.py and nearbit/fusion/pipeline.py; each function below names the Python
 * it follows, and follows it operation by operation (numpy's np.mod, max/min with NaN, the
 * order of the sums) so that the double build agrees to rounding.
 */
#include "nb_kf3.h"

#define NX 4
#define NSIG 9 /* 2 n + 1 sigma points */

/* UKF weights: n = 4, alpha = 1, beta = 2, kappa = 0 (TrajectoryUKF.__init__) */
#define UKF_ALPHA NB_R(1.0)
#define UKF_BETA NB_R(2.0)
#define UKF_KAPPA NB_R(0.0)
#define UKF_LAMBDA (UKF_ALPHA * UKF_ALPHA * (NB_R(4.0) + UKF_KAPPA) - NB_R(4.0))
#define UKF_C (NB_R(4.0) + UKF_LAMBDA)
#define UKF_W (NB_R(0.5) / UKF_C)
#define UKF_WM0 (UKF_LAMBDA / UKF_C)
#define UKF_WC0 (UKF_LAMBDA / UKF_C + (NB_R(1.0) - UKF_ALPHA * UKF_ALPHA + UKF_BETA))

#define DEG (NB_PI / NB_R(180.0)) /* np.radians: x * (pi / 180) */
#define JACOBI_SWEEPS 32

static const nb_kf3_settings default_settings = NB_KF3_SETTINGS_DEFAULT;

/* numpy.mod(a, 2 pi): fmod, moved into [0, 2 pi) when of the other sign; 0 is +0. For a in
 * [-4 pi, 4 pi) without the fmod call, with the same bits (as nb_angles' nb_mod: there fmod
 * is a, a - 2 pi or a + 2 pi, each exact) */
static nb_real mod_2pi(nb_real a) {
    nb_real m;
    if (a >= NB_R(0.0)) {
        if (a < NB_TWO_PI) return a == NB_R(0.0) ? NB_R(0.0) : a;
        if (a < NB_R(2.0) * NB_TWO_PI) return a - NB_TWO_PI;
    } else if (a >= -NB_TWO_PI) {
        return a + NB_TWO_PI;
    } else if (a >= NB_R(-2.0) * NB_TWO_PI) {
        return (a + NB_TWO_PI) + NB_TWO_PI;
    }
    m = nb_fmod(a, NB_TWO_PI);
    if (m != NB_R(0.0)) {
        if (m < NB_R(0.0)) m += NB_TWO_PI;
    } else {
        m = NB_R(0.0);
    }
    return m;
}

/* the circular residual of an azimuth: np.mod(d + pi, 2 pi) - pi */
static nb_real wrap_pi(nb_real d) { return mod_2pi(d + NB_PI) - NB_PI; }

/* Python's max(a, b) and min(a, b): a unless b is larger / smaller (a NaN a stays) */
static nb_real py_max(nb_real a, nb_real b) { return (b > a) ? b : a; }
static nb_real py_min(nb_real a, nb_real b) { return (b < a) ? b : a; }

static nb_real norm3(const nb_real v[3]) { return nb_sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]); }

static void cross3(const nb_real a[3], const nb_real b[3], nb_real c[3]) {
    c[0] = a[1] * b[2] - a[2] * b[1];
    c[1] = a[2] * b[0] - a[0] * b[2];
    c[2] = a[0] * b[1] - a[1] * b[0];
}

/* ------------------------------------------------------------------ helpers (kf3.py) */
void nb_kf3_axis(nb_real inc, nb_real azi, nb_real t[3]) {
    nb_real s = nb_sin(inc); /* once: the same value numpy computes twice */
    t[0] = s * nb_cos(azi);
    t[1] = s * nb_sin(azi);
    t[2] = nb_cos(inc);
}

void nb_kf3_angles_of(const nb_real t[3], nb_real *inc, nb_real *azi) {
    *inc = nb_atan2(nb_hypot(t[0], t[1]), t[2]);
    *azi = mod_2pi(nb_atan2(t[1], t[0]));
}

nb_real nb_kf3_dogleg(const nb_real t0[3], const nb_real t1[3]) {
    nb_real c[3];
    cross3(t0, t1, c);
    return nb_atan2(norm3(c), t0[0] * t1[0] + t0[1] * t1[1] + t0[2] * t1[2]);
}

void nb_kf3_constant_curvature_step(const nb_real t_prev[3], const nb_real t_cur[3], nb_real ratio,
                                    nb_real out[3]) {
    nb_real g = nb_kf3_dogleg(t_prev, t_cur), n;
    int i;
    if (g > NB_R(1e-9)) {
        nb_real dg = g * ratio, a = nb_sin(g + dg), b = nb_sin(dg), sg = nb_sin(g);
        for (i = 0; i < 3; ++i) out[i] = (a * t_cur[i] - b * t_prev[i]) / sg;
    } else {
        for (i = 0; i < 3; ++i) out[i] = (NB_R(1.0) + ratio) * t_cur[i] - ratio * t_prev[i];
    }
    n = norm3(out);
    for (i = 0; i < 3; ++i) out[i] /= n;
}

/* extrapolate_arc, the part of one row that depends on the state alone: the two axes, the
 * dogleg between them and the sine it is divided by */
static void arc_prepare(const nb_real x[4], nb_kf3_arc *arc) {
    nb_real c[3], g;
    int i;
    for (i = 0; i < 4; ++i) arc->x[i] = x[i];
    nb_kf3_axis(x[0], x[1], arc->t_cur);
    nb_kf3_axis(x[2], x[3], arc->t_prev);
    cross3(arc->t_prev, arc->t_cur, c);
    g = nb_atan2(norm3(c), arc->t_prev[0] * arc->t_cur[0] + arc->t_prev[1] * arc->t_cur[1] +
                               arc->t_prev[2] * arc->t_cur[2]);
    arc->g = g;
    arc->sin_g = nb_sin(g > NB_R(1e-9) ? g : NB_R(1.0));
}

/* the rest of the row: the arc carried ds_since beyond the station */
static void arc_row(const nb_kf3_arc *arc, nb_real last_ds, nb_real ds_since, nb_real *inc, nb_real *azi) {
    const nb_real g = arc->g;
    nb_real t[3], ratio, dg, a, b, n;
    int i, big;
    /* np.minimum propagates NaN (only reachable with ds_since / last_ds NaN: not here) */
    if (last_ds > NB_R(0.0) && ds_since > NB_R(0.0)) {
        ratio = ds_since / last_ds;
        ratio = (ratio > NB_R(10.0)) ? NB_R(10.0) : ratio;
    } else {
        ratio = NB_R(0.0);
    }
    big = g > NB_R(1e-9);
    dg = g * ratio;
    a = big ? nb_sin(g + dg) / arc->sin_g : NB_R(1.0) + ratio;
    b = big ? nb_sin(dg) / arc->sin_g : ratio;
    for (i = 0; i < 3; ++i) t[i] = a * arc->t_cur[i] - b * arc->t_prev[i];
    n = norm3(t);
    for (i = 0; i < 3; ++i) t[i] /= n;
    nb_kf3_angles_of(t, inc, azi);
}

/* extrapolate_arc, one row */
void nb_kf3_extrapolate_arc(const nb_real x[4], nb_real last_ds, nb_real ds_since, nb_real *inc, nb_real *azi) {
    nb_kf3_arc arc;
    arc_prepare(x, &arc);
    arc_row(&arc, last_ds, ds_since, inc, azi);
}

/* ------------------------------------------------------------------ the UKF */
void nb_kf3_init(nb_kf3_state *st, const nb_kf3_settings *settings, int use_depth) {
    int i, j;
    st->s = settings ? *settings : default_settings;
    for (i = 0; i < NX; ++i) {
        st->x[i] = NB_NAN;
        for (j = 0; j < NX; ++j) st->P[i][j] = NB_R(0.0);
    }
    st->last_ds = NB_NAN;
    st->n_stations = 0;
    st->use_depth = use_depth ? 1 : 0;
}

/* _q_sigma: 1 sigma of the departure from constant curvature over one interval (rad) */
static nb_real q_sigma(const nb_kf3_state *st, nb_real ds, nb_real dt) {
    nb_real depth_part = st->use_depth ? st->s.curvature_sigma_deg_per_30m / NB_R(30.0) * ds : NB_R(0.0);
    return (depth_part + st->s.curvature_sigma_deg_per_s * dt) * DEG;
}

/* Lower Cholesky factor of a (the lower triangle read, as numpy.linalg.cholesky); 0 when a is
 * not numerically positive definite (numpy's LinAlgError). */
static int cholesky4(const nb_real a[NX][NX], nb_real L[NX][NX]) {
    int i, j, k;
    for (i = 0; i < NX; ++i)
        for (j = 0; j < NX; ++j) L[i][j] = NB_R(0.0);
    for (j = 0; j < NX; ++j) {
        nb_real d = a[j][j];
        for (k = 0; k < j; ++k) d -= L[j][k] * L[j][k];
        if (!(d > NB_R(0.0))) return 0; /* also NaN */
        L[j][j] = nb_sqrt(d);
        for (i = j + 1; i < NX; ++i) {
            nb_real s = a[i][j];
            for (k = 0; k < j; ++k) s -= L[i][k] * L[j][k];
            L[i][j] = s / L[j][j];
        }
    }
    return 1;
}

/* Eigen-decomposition of the symmetric 4x4 a (cyclic Jacobi): eigenvalues w ascending, the
 * eigenvectors the columns of v (numpy.linalg.eigh's order; the signs of the columns may
 * differ, which leaves the sigma-point set the same). */
static void jacobi4(const nb_real a_in[NX][NX], nb_real w[NX], nb_real v[NX][NX]) {
    nb_real a[NX][NX];
    int i, j, k, p, q, sweep;
    for (i = 0; i < NX; ++i)
        for (j = 0; j < NX; ++j) {
            a[i][j] = a_in[i][j];
            v[i][j] = (i == j) ? NB_R(1.0) : NB_R(0.0);
        }
    for (sweep = 0; sweep < JACOBI_SWEEPS; ++sweep) {
        nb_real off = NB_R(0.0);
        for (p = 0; p < NX; ++p)
            for (q = p + 1; q < NX; ++q) off += nb_fabs(a[p][q]);
        if (!(off > NB_R(0.0))) break; /* diagonal (or NaN: give up) */
        for (p = 0; p < NX; ++p)
            for (q = p + 1; q < NX; ++q) {
                nb_real apq = a[p][q], app, aqq, g, theta, t, c, s;
                if (apq == NB_R(0.0)) continue;
                app = a[p][p];
                aqq = a[q][q];
                g = NB_R(100.0) * nb_fabs(apq);
                if (sweep > 3 && nb_fabs(app) + g == nb_fabs(app) && nb_fabs(aqq) + g == nb_fabs(aqq)) {
                    a[p][q] = a[q][p] = NB_R(0.0); /* below the rounding of both diagonals */
                    continue;
                }
                theta = (aqq - app) / (NB_R(2.0) * apq);
                t = NB_R(1.0) / (nb_fabs(theta) + nb_hypot(theta, NB_R(1.0)));
                if (theta < NB_R(0.0)) t = -t;
                c = NB_R(1.0) / nb_sqrt(t * t + NB_R(1.0));
                s = t * c;
                for (k = 0; k < NX; ++k) { /* a <- a J */
                    nb_real akp = a[k][p], akq = a[k][q];
                    a[k][p] = c * akp - s * akq;
                    a[k][q] = s * akp + c * akq;
                }
                for (k = 0; k < NX; ++k) { /* a <- J^T a */
                    nb_real apk = a[p][k], aqk = a[q][k];
                    a[p][k] = c * apk - s * aqk;
                    a[q][k] = s * apk + c * aqk;
                }
                a[p][q] = a[q][p] = NB_R(0.0);
                for (k = 0; k < NX; ++k) { /* v <- v J */
                    nb_real vkp = v[k][p], vkq = v[k][q];
                    v[k][p] = c * vkp - s * vkq;
                    v[k][q] = s * vkp + c * vkq;
                }
            }
    }
    for (i = 0; i < NX; ++i) w[i] = a[i][i];
    /* ascending (insertion sort of the columns) */
    for (i = 1; i < NX; ++i) {
        for (j = i; j > 0 && w[j] < w[j - 1]; --j) {
            nb_real tw = w[j];
            w[j] = w[j - 1];
            w[j - 1] = tw;
            for (k = 0; k < NX; ++k) {
                nb_real tv = v[k][j];
                v[k][j] = v[k][j - 1];
                v[k][j - 1] = tv;
            }
        }
    }
}

/* _sigma_points */
int nb_kf3_sigma_points(const nb_kf3_state *st, nb_real pts[9][4]) {
    nb_real a[NX][NX], L[NX][NX];
    int i, j, chol = 1;
    for (i = 0; i < NX; ++i)
        for (j = 0; j < NX; ++j) a[i][j] = UKF_C * st->P[i][j];
    if (!cholesky4((const nb_real(*)[NX])a, L)) {
        nb_real w[NX], v[NX][NX];
        chol = 0;
        for (i = 0; i < NX; ++i)
            for (j = 0; j < NX; ++j) a[i][j] = NB_R(0.5) * (st->P[i][j] + st->P[j][i]);
        jacobi4((const nb_real(*)[NX])a, w, v);
        for (j = 0; j < NX; ++j) {
            nb_real sj = nb_sqrt(py_max(w[j], NB_R(1e-18)) * UKF_C); /* np.maximum: NaN stays */
            for (i = 0; i < NX; ++i) L[i][j] = v[i][j] * sj;
        }
    }
    for (j = 0; j < NX; ++j) pts[0][j] = st->x[j];
    for (i = 0; i < NX; ++i)
        for (j = 0; j < NX; ++j) {
            pts[1 + i][j] = st->x[j] + L[j][i];
            pts[5 + i][j] = st->x[j] - L[j][i];
        }
    return chol;
}

static nb_real weight_m(int i) { return i == 0 ? UKF_WM0 : UKF_W; }
static nb_real weight_c(int i) { return i == 0 ? UKF_WC0 : UKF_W; }

void nb_kf3_station(nb_kf3_state *st, nb_real ds, nb_real dt, nb_real inc, nb_real azi, nb_real sig_inc,
                    nb_real sig_azi) {
    nb_real floor = st->s.min_measurement_sigma_deg * DEG;
    nb_real r0, r1, xm[NX], P[NX][NX], q, sin_i, y0, y1, S00, S01, S10, S11, det, i00, i01, i10, i11;
    nb_real K[NX][2], ikh[NX][NX], A[NX][NX];
    int i, j, k, remeasure;
    r0 = py_max(sig_inc, floor);
    r0 = r0 * r0;
    r1 = py_max(sig_azi, floor);
    r1 = r1 * r1;
    if (st->n_stations == 0) {
        st->x[0] = inc;
        st->x[1] = azi;
        st->x[2] = inc;
        st->x[3] = azi;
        for (i = 0; i < NX; ++i)
            for (j = 0; j < NX; ++j) st->P[i][j] = NB_R(0.0);
        st->P[0][0] = r0;
        st->P[1][1] = r1;
        st->P[2][2] = r0;
        st->P[3][3] = r1;
        st->n_stations = 1;
        st->last_ds = ds;
        return;
    }
    if (st->n_stations == 1) {
        /* second station: no curvature known yet; take the measurement, keep the first */
        nb_real p00 = st->P[0][0], p11 = st->P[1][1];
        st->x[2] = st->x[0];
        st->x[3] = st->x[1];
        st->x[0] = inc;
        st->x[1] = azi;
        for (i = 0; i < NX; ++i)
            for (j = 0; j < NX; ++j) st->P[i][j] = NB_R(0.0);
        st->P[0][0] = r0;
        st->P[1][1] = r1;
        st->P[2][2] = p00;
        st->P[3][3] = p11;
        st->n_stations = 2;
        st->last_ds = ds;
        return;
    }
    remeasure = st->use_depth && ds <= NB_R(0.0);
    if (remeasure) {
        /* no depth drilled since the last station: the same station is measured again */
        for (i = 0; i < NX; ++i) {
            xm[i] = st->x[i];
            for (j = 0; j < NX; ++j) P[i][j] = st->P[i][j];
        }
    } else {
        nb_real pts[NSIG][NX], prop[NSIG][NX], d[NSIG][NX], ratio, ss, sc;
        ratio = st->last_ds > NB_R(0.0) ? ds / st->last_ds : NB_R(1.0);
        ratio = py_min(ratio, NB_R(10.0));
        (void)nb_kf3_sigma_points(st, pts);
        for (k = 0; k < NSIG; ++k) {
            nb_real t_prev[3], t_cur[3], nxt[3];
            nb_kf3_axis(pts[k][2], pts[k][3], t_prev);
            nb_kf3_axis(pts[k][0], pts[k][1], t_cur);
            nb_kf3_constant_curvature_step(t_prev, t_cur, ratio, nxt);
            nb_kf3_angles_of(nxt, &prop[k][0], &prop[k][1]);
            prop[k][2] = pts[k][0];
            prop[k][3] = pts[k][1];
        }
        /* _mean: weighted, the azimuths circular */
        for (j = 0; j < NX; ++j) {
            nb_real m = NB_R(0.0);
            for (k = 0; k < NSIG; ++k) m += weight_m(k) * prop[k][j];
            xm[j] = m;
        }
        for (j = 1; j < NX; j += 2) {
            ss = NB_R(0.0);
            sc = NB_R(0.0);
            for (k = 0; k < NSIG; ++k) ss += weight_m(k) * nb_sin(prop[k][j]);
            for (k = 0; k < NSIG; ++k) sc += weight_m(k) * nb_cos(prop[k][j]);
            xm[j] = mod_2pi(nb_atan2(ss, sc));
        }
        /* _resid, then P = sum wc d d^T */
        for (k = 0; k < NSIG; ++k) {
            for (j = 0; j < NX; ++j) d[k][j] = prop[k][j] - xm[j];
            d[k][1] = wrap_pi(d[k][1]);
            d[k][3] = wrap_pi(d[k][3]);
        }
        for (i = 0; i < NX; ++i)
            for (j = 0; j < NX; ++j) {
                nb_real s = NB_R(0.0);
                for (k = 0; k < NSIG; ++k) s += weight_c(k) * d[k][i] * d[k][j];
                P[i][j] = s;
            }
    }
    q = q_sigma(st, ds, dt);
    q = q * q;
    sin_i = py_max(nb_sin(xm[0]), NB_R(0.02));
    P[0][0] += q;
    P[1][1] += q / (sin_i * sin_i);
    /* measurement: the new station's (I, A), linear in the state: a plain KF update */
    y0 = inc - xm[0];
    y1 = wrap_pi(azi - xm[1]);
    S00 = P[0][0] + r0;
    S01 = P[0][1];
    S10 = P[1][0];
    S11 = P[1][1] + r1;
    det = S00 * S11 - S01 * S10;
    i00 = S11 / det;
    i01 = -S01 / det;
    i10 = -S10 / det;
    i11 = S00 / det;
    for (i = 0; i < NX; ++i) {
        K[i][0] = P[i][0] * i00 + P[i][1] * i10;
        K[i][1] = P[i][0] * i01 + P[i][1] * i11;
    }
    for (i = 0; i < NX; ++i) st->x[i] = xm[i] + (K[i][0] * y0 + K[i][1] * y1);
    st->x[1] = mod_2pi(st->x[1]);
    st->x[3] = mod_2pi(st->x[3]);
    /* Joseph form: (I - K H) P (I - K H)^T + K R K^T */
    for (i = 0; i < NX; ++i)
        for (j = 0; j < NX; ++j) ikh[i][j] = ((i == j) ? NB_R(1.0) : NB_R(0.0)) - (j < 2 ? K[i][j] : NB_R(0.0));
    for (i = 0; i < NX; ++i)
        for (j = 0; j < NX; ++j) {
            nb_real s = NB_R(0.0);
            for (k = 0; k < NX; ++k) s += ikh[i][k] * P[k][j];
            A[i][j] = s;
        }
    for (i = 0; i < NX; ++i)
        for (j = 0; j < NX; ++j) {
            nb_real s = NB_R(0.0);
            for (k = 0; k < NX; ++k) s += A[i][k] * ikh[j][k];
            st->P[i][j] = s + (K[i][0] * r0 * K[j][0] + K[i][1] * r1 * K[j][1]);
        }
    if (remeasure) return;
    st->n_stations += 1;
    st->last_ds = ds;
}

/* the state extrapolate_arc is given: x, or (x0, x1, x0, x1) after one station */
static void carried_state(const nb_kf3_state *st, nb_real x[4]) {
    x[0] = st->x[0];
    x[1] = st->x[1];
    x[2] = st->n_stations > 1 ? st->x[2] : st->x[0];
    x[3] = st->n_stations > 1 ? st->x[3] : st->x[1];
}

void nb_kf3_extrapolate(const nb_kf3_state *st, nb_real ds_since, nb_real *inc, nb_real *azi) {
    nb_real x[4];
    if (st->n_stations == 0) {
        *inc = *azi = NB_NAN;
        return;
    }
    carried_state(st, x);
    nb_kf3_extrapolate_arc(x, st->last_ds, ds_since, inc, azi);
}

/* ------------------------------------------------------------------ the station driver */
void nb_stations_init(nb_stations_state *st, const nb_kf3_settings *settings) {
    int i;
    nb_kf3_init(&st->ukf_depth, settings, 1);
    nb_kf3_init(&st->ukf_time, settings, 0);
    st->sum[0] = st->sum[1] = st->sum[2] = NB_R(0.0);
    st->sig_inc = st->sig_azi = NB_NAN;
    st->md_station = NB_NAN;
    st->t_station = NB_TIME_NONE;
    st->n = 0;
    st->active = NB_STATIONS_NONE;
    for (i = 0; i < 4; ++i) st->arc.x[i] = NB_NAN; /* no prepared arc */
}

const nb_kf3_state *nb_stations_active(const nb_stations_state *st) {
    if (st->active == NB_STATIONS_DEPTH) return &st->ukf_depth;
    if (st->active == NB_STATIONS_TIME) return &st->ukf_time;
    return 0;
}

/* StationDriver._advance; returns the active filter (NULL before any station) and the arc
 * length since its last station */
static nb_kf3_state *advance(nb_stations_state *st, nb_time t, nb_real md, nb_real inc, nb_real azi,
                             nb_real sig_inc, nb_real sig_azi, nb_real *since) {
    nb_kf3_state *ukf;
    nb_real dt, dmd;
    int have_md, use_depth, due, i;
    if (nb_isfinite(inc) && nb_isfinite(azi)) {
        nb_real a[3];
        nb_kf3_axis(inc, azi, a);
        for (i = 0; i < 3; ++i) st->sum[i] += a[i];
        st->n += 1;
        st->sig_inc = sig_inc;
        st->sig_azi = sig_azi;
    }
    have_md = nb_isfinite(md);
    if (st->active == NB_STATIONS_NONE) {
        if (st->n == 0) {
            *since = NB_R(0.0);
            return 0;
        }
        st->t_station = t;
        st->md_station = md;
        st->active = have_md ? NB_STATIONS_DEPTH : NB_STATIONS_TIME;
    }
    if (st->active == NB_STATIONS_TIME && have_md && st->ukf_time.n_stations >= 1) {
        /* the depth has become known: from here on stations are spaced in depth; the time
         * filter's state seeds the depth filter (its last interval has no depth length) */
        nb_kf3_state *d = &st->ukf_depth;
        int j;
        for (i = 0; i < NX; ++i) {
            d->x[i] = st->ukf_time.x[i];
            for (j = 0; j < NX; ++j) d->P[i][j] = st->ukf_time.P[i][j];
        }
        d->n_stations = st->ukf_time.n_stations;
        d->last_ds = NB_NAN;
        st->active = NB_STATIONS_DEPTH;
        st->md_station = md;
    }
    ukf = st->active == NB_STATIONS_DEPTH ? &st->ukf_depth : &st->ukf_time;
    use_depth = st->active == NB_STATIONS_DEPTH;
    dt = nb_tdiff(t, st->t_station);
    dmd = (use_depth && have_md && nb_isfinite(st->md_station)) ? md - st->md_station : NB_R(0.0);
    due = dt >= ukf->s.station_spacing_s || (use_depth && dmd >= ukf->s.station_spacing_m);
    if (st->n && (due || ukf->n_stations == 0)) {
        nb_real m[3], nm, si, ai, ds;
        for (i = 0; i < 3; ++i) m[i] = st->sum[i] / (nb_real)st->n;
        nm = norm3(m);
        for (i = 0; i < 3; ++i) m[i] /= nm;
        nb_kf3_angles_of(m, &si, &ai);
        ds = use_depth ? py_max(dmd, NB_R(0.0)) : dt;
        nb_kf3_station(ukf, ds, dt, si, ai, st->sig_inc, st->sig_azi);
        st->sum[0] = st->sum[1] = st->sum[2] = NB_R(0.0);
        st->n = 0;
        st->t_station = t;
        if (have_md) st->md_station = md;
        dt = NB_R(0.0);
        dmd = NB_R(0.0);
    }
    *since = use_depth ? dmd : dt;
    return ukf;
}

void nb_stations_step(nb_stations_state *st, nb_time t, nb_real md, nb_real inc, nb_real azi, nb_real sig_inc,
                      nb_real sig_azi, nb_real *inc_out, nb_real *azi_out) {
    nb_real since, x[4];
    const nb_kf3_state *ukf = advance(st, t, md, inc, azi, sig_inc, sig_azi, &since);
    int i;
    *inc_out = *azi_out = NB_NAN;
    if (ukf == 0 || ukf->n_stations == 0) return;
    carried_state(ukf, x);
    for (i = 0; i < 4; ++i)
        if (!nb_isfinite(x[i])) return; /* batch: rows with a non-finite state stay NaN */
    /* the state changes only at a station: the arc's state part is prepared once for it (kept
     * while x is the same bit for bit, the sign of a zero too), the same values as each row's */
    for (i = 0; i < 4; ++i)
        if (!(st->arc.x[i] == x[i] && !signbit(st->arc.x[i]) == !signbit(x[i]))) break;
    if (i < 4) arc_prepare(x, &st->arc);
    arc_row(&st->arc, ukf->last_ds, since, inc_out, azi_out);
}
