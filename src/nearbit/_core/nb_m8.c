/*
 * nb_m8.c: M8, fluxgate interference correction from one revolution (see nb_m8.h).
 * Follows nearbit.fusion.magnetic.MagneticInterferenceCorrector operation by operation.
 */
#include "nb_m8.h"

enum { S_U, S_V, S_UU, S_UV, S_VV, S_UUU, S_UUV, S_UVV, S_VVV, S_UUUU, S_UUVV, S_VVVV, S_W };

void nb_m8_init(nb_m8_state *st, const nb_m8_settings *settings, nb_real total_field_ut) {
    static const nb_m8_settings defaults = NB_M8_SETTINGS_DEFAULT;
    int i;
    st->s = settings ? *settings : defaults;
    st->total = total_field_ut;
    st->inv_total = NB_R(1.0) / total_field_ut;
    st->angle = NB_R(0.0);
    for (i = 0; i < 3; ++i) st->ref[i] = st->bmin[i] = st->bmax[i] = NB_R(0.0);
    for (i = 0; i < NB_M8_NSUM; ++i) st->sum[i] = NB_R(0.0);
    st->corr[0] = NB_R(0.0);
    st->corr[1] = NB_R(0.0);
    st->corr[2] = NB_R(1.0);
    st->corr[3] = NB_R(1.0);
    st->corr_time = NB_TIME_NONE;
    st->t_last = NB_TIME_NONE;
    st->count = 0;
    st->n_avg = 0;
    st->valid = 0;
    st->dead = 0;
    st->n_fits = 0;
    st->n_rejected = 0;
}

static void restart(nb_m8_state *st) {
    st->count = 0;
    st->angle = NB_R(0.0);
}

/* one sample into the window's min/max and sums */
static void add(nb_m8_state *st, nb_real bx, nb_real by, nb_real bz) {
    nb_real u, v, uu, uv, vv, inv;
    nb_real *m = st->sum;
    int32_t n = st->count;
    int i;
    if (n == 0) {
        st->ref[0] = st->bmin[0] = st->bmax[0] = bx;
        st->ref[1] = st->bmin[1] = st->bmax[1] = by;
        st->ref[2] = st->bmin[2] = st->bmax[2] = bz;
        for (i = 0; i < NB_M8_NSUM; ++i) m[i] = NB_R(0.0); /* the reference: u = v = w = 0 */
        st->count = 1;
        return;
    }
    if (n > st->s.window_max) return; /* too long to be fitted: nothing more to learn */
    st->count = n + 1;
    if (bx < st->bmin[0]) st->bmin[0] = bx;
    if (bx > st->bmax[0]) st->bmax[0] = bx;
    if (by < st->bmin[1]) st->bmin[1] = by;
    if (by > st->bmax[1]) st->bmax[1] = by;
    if (bz < st->bmin[2]) st->bmin[2] = bz;
    if (bz > st->bmax[2]) st->bmax[2] = bz;
    inv = st->inv_total;
    u = (bx - st->ref[0]) * inv;
    v = (by - st->ref[1]) * inv;
    uu = u * u;
    uv = u * v;
    vv = v * v;
    m[S_U] += u;
    m[S_V] += v;
    m[S_UU] += uu;
    m[S_UV] += uv;
    m[S_VV] += vv;
    m[S_UUU] += uu * u;
    m[S_UUV] += uu * v;
    m[S_UVV] += u * vv;
    m[S_VVV] += vv * v;
    m[S_UUUU] += uu * uu;
    m[S_UUVV] += uu * vv;
    m[S_VVVV] += vv * vv;
    m[S_W] += (bz - st->ref[2]) * inv;
}

int nb_m8_solve4(const nb_real a[4][4], const nb_real b[4], nb_real x[4]) {
    nb_real L[4][4], y[4], s, d;
    int i, j, k;
    for (j = 0; j < 4; ++j) {
        s = a[j][j];
        for (k = 0; k < j; ++k) s = s - L[j][k] * L[j][k];
        if (!(s > NB_M8_PIVOT_TOL * a[j][j])) return 0;
        d = nb_sqrt(s);
        L[j][j] = d;
        for (i = j + 1; i < 4; ++i) {
            s = a[i][j];
            for (k = 0; k < j; ++k) s = s - L[i][k] * L[j][k];
            L[i][j] = s / d;
        }
    }
    for (i = 0; i < 4; ++i) {
        s = b[i];
        for (k = 0; k < i; ++k) s = s - L[i][k] * y[k];
        y[i] = s / L[i][i];
    }
    for (i = 3; i >= 0; --i) {
        s = y[i];
        for (k = i + 1; k < 4; ++k) s = s - L[k][i] * x[k];
        x[i] = s / L[i][i];
    }
    return 1;
}

int nb_m8_ellipse(const nb_real m[NB_M8_NSUM], int32_t n, nb_real fit[4]) {
    nb_real a[4][4], b[4], p[4], beta, uc, vc, ru2, ru;
    a[0][0] = m[S_VVVV]; a[0][1] = m[S_UVV]; a[0][2] = m[S_VVV]; a[0][3] = m[S_VV];
    a[1][0] = m[S_UVV];  a[1][1] = m[S_UU];  a[1][2] = m[S_UV];  a[1][3] = m[S_U];
    a[2][0] = m[S_VVV];  a[2][1] = m[S_UV];  a[2][2] = m[S_VV];  a[2][3] = m[S_V];
    a[3][0] = m[S_VV];   a[3][1] = m[S_U];   a[3][2] = m[S_V];   a[3][3] = (nb_real)n;
    b[0] = -m[S_UUVV];
    b[1] = -m[S_UUU];
    b[2] = -m[S_UUV];
    b[3] = -m[S_UU];
    if (!nb_m8_solve4((const nb_real(*)[4])a, b, p)) return 0;
    beta = p[0];
    if (!(beta > NB_R(0.0))) return 0;
    uc = NB_R(-0.5) * p[1];
    vc = NB_R(-0.5) * p[2] / beta;
    ru2 = uc * uc + beta * vc * vc - p[3];
    if (!(ru2 > NB_R(0.0))) return 0;
    ru = nb_sqrt(ru2);
    fit[0] = uc;
    fit[1] = vc;
    fit[2] = ru;
    fit[3] = ru / nb_sqrt(beta);
    return 1;
}

/* RMS over the window of q = su^2 (u - uc)^2 + sv^2 (v - vc)^2 - rho^2, expanded in the sums */
static nb_real algebraic_rms(const nb_real m[NB_M8_NSUM], int32_t n, nb_real uc, nb_real vc, nb_real su,
                             nb_real sv, nb_real rho) {
    nb_real A = su * su, G = sv * sv, du, ev, k, s, ms, nn = (nb_real)n;
    du = NB_R(-2.0) * uc * A;
    ev = NB_R(-2.0) * vc * G;
    k = A * uc * uc + G * vc * vc - rho * rho;
    s = A * A * m[S_UUUU] + G * G * m[S_VVVV] + NB_R(2.0) * A * G * m[S_UUVV]
        + du * du * m[S_UU] + ev * ev * m[S_VV] + k * k * nn
        + NB_R(2.0) * A * du * m[S_UUU] + NB_R(2.0) * A * ev * m[S_UUV] + NB_R(2.0) * A * k * m[S_UU]
        + NB_R(2.0) * G * du * m[S_UVV] + NB_R(2.0) * G * ev * m[S_VVV] + NB_R(2.0) * G * k * m[S_VV]
        + NB_R(2.0) * du * ev * m[S_UV] + NB_R(2.0) * du * k * m[S_U] + NB_R(2.0) * ev * k * m[S_V];
    ms = s / nn;
    return ms > NB_R(0.0) ? nb_sqrt(ms) : NB_R(0.0);
}

static void fit_window(nb_m8_state *st, nb_time t) {
    const nb_m8_settings *s = &st->s;
    const nb_real *mn = st->bmin, *mx = st->bmax, *ref = st->ref, *m = st->sum;
    nb_real total = st->total, inv = st->inv_total;
    nb_real bz, r0sq, r0, r0_field, cx, cy, rx, ry, uc, vc, radius, sx, sy, rms, resid, nw[4];
    int32_t n = st->count, k, sm;
    int dead = 0, i;
    if (n > s->window_max) return; /* more samples than a window may hold: not fitted */
    if (mx[2] - mn[2] > s->max_bz_change_ut) {
        st->n_rejected += 1;
        return;
    }
    bz = ref[2] + total * (m[S_W] / (nb_real)n);
    r0sq = total * total - bz * bz;
    if (r0sq <= (NB_R(0.02) * total) * (NB_R(0.02) * total)) return; /* axis along the field */
    r0 = nb_sqrt(r0sq);
    if (mx[0] - mn[0] < s->dead_axis_ut) dead |= NB_M8_DEAD_X;
    if (mx[1] - mn[1] < s->dead_axis_ut) dead |= NB_M8_DEAD_Y;
    st->dead = dead;
    if (dead) {
        st->n_rejected += 1;
        return;
    }
    if (s->method == NB_M8_MINMAX) {
        cx = NB_R(0.5) * (mx[0] + mn[0]);
        cy = NB_R(0.5) * (mx[1] + mn[1]);
        rx = NB_R(0.5) * (mx[0] - mn[0]);
        ry = NB_R(0.5) * (mx[1] - mn[1]);
        uc = (cx - ref[0]) * inv;
        vc = (cy - ref[1]) * inv;
    } else {
        nb_real f[4];
        if (!nb_m8_ellipse(m, n, f)) {
            st->n_rejected += 1;
            return;
        }
        uc = f[0];
        vc = f[1];
        cx = ref[0] + total * uc;
        cy = ref[1] + total * vc;
        rx = total * f[2];
        ry = total * f[3];
    }
    radius = NB_R(0.5) * (rx + ry);
    r0_field = r0;
    if (s->radius == NB_M8_RADIUS_MEAN) r0 = nb_sqrt(rx * ry);
    sx = r0 / rx;
    sy = r0 / ry;
    rms = algebraic_rms(m, n, uc, vc, sx, sy, r0 * inv);
    resid = rms * (total * total) / (NB_R(2.0) * r0);
    if (nb_fabs(radius / r0_field - NB_R(1.0)) > s->radius_tolerance || resid > s->max_residual_ut) {
        st->n_rejected += 1;
        return;
    }
    sm = s->smoothing_fits < 1 ? 1 : s->smoothing_fits;
    k = st->n_avg + 1 < sm ? st->n_avg + 1 : sm;
    st->n_avg = k;
    nw[0] = cx;
    nw[1] = cy;
    nw[2] = sx;
    nw[3] = sy;
    for (i = 0; i < 4; ++i) st->corr[i] = k == 1 ? nw[i] : st->corr[i] + (nw[i] - st->corr[i]) / (nb_real)k;
    st->valid = 1;
    st->corr_time = t;
    st->n_fits += 1;
}

void nb_m8_apply(const nb_m8_state *st, const nb_real mag[3], nb_real out[3]) {
    nb_real z = mag[2];
    out[0] = (mag[0] - st->corr[0]) * st->corr[2];
    out[1] = (mag[1] - st->corr[1]) * st->corr[3];
    out[2] = z;
}

void nb_m8_update(nb_m8_state *st, nb_time t, const nb_real mag[3], nb_real omega_z, nb_real dt, int gap,
                  nb_real out[3]) {
    st->t_last = t;
    if (gap) {
        /* the turns over a gap were not seen: the window restarts (as after a stop) */
        restart(st);
        dt = NB_R(0.0);
    }
    if (nb_isfinite(mag[0]) && nb_isfinite(mag[1]) && nb_isfinite(mag[2])) {
        if (nb_isfinite(omega_z) && nb_fabs(omega_z) * NB_R(60.0) / NB_TWO_PI >= st->s.min_rpm) {
            if (st->s.method != NB_M8_OFF) {
                st->angle += nb_fabs(omega_z) * dt;
                add(st, mag[0], mag[1], mag[2]);
                if (st->angle >= NB_TWO_PI * st->s.revs_per_fit) {
                    fit_window(st, t);
                    restart(st);
                }
            }
        } else {
            /* a stop breaks the window: the next fit needs a fresh revolution */
            restart(st);
        }
    }
    nb_m8_apply(st, mag, out);
}

int nb_m8_correction(const nb_m8_state *st, nb_real corr[4]) {
    int i;
    for (i = 0; i < 4; ++i) corr[i] = st->corr[i];
    return st->valid;
}

int nb_m8_dead(const nb_m8_state *st) { return st->dead; }
