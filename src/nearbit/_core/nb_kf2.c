/*
 * nb_kf2.c: KF2, along-hole motion and measured depth (see nb_kf2.h; the reference is
 * nearbit.fusion.kf2.DepthFilter).
 */
#include "nb_kf2.h"

/* Python's max(a, b) and min(a, b) (the first argument unless the second compares larger /
 * smaller: a NaN first argument is kept) */
static nb_real py_max(nb_real a, nb_real b) { return b > a ? b : a; }
static nb_real py_min(nb_real a, nb_real b) { return b < a ? b : a; }

void nb_kf2_init(nb_kf2_state *st, const nb_kf2_settings *settings) {
    const nb_kf2_settings d = NB_KF2_SETTINGS_DEFAULT;
    const nb_real v0 = NB_R(50.0) / NB_R(3600.0);
    int i, j;
    st->s = settings ? *settings : d;
    st->x[0] = st->s.start_md_m;
    st->x[1] = NB_R(0.0);
    st->x[2] = NB_R(0.0);
    for (i = 0; i < 3; ++i)
        for (j = 0; j < 3; ++j) st->P[i][j] = NB_R(0.0);
    st->P[0][0] = NB_R(1e4);
    st->P[1][1] = v0 * v0;
    st->P[2][2] = NB_R(1e-8);
    st->have_depth = 0;
    st->anchor_md = NB_NAN;
    st->drill_time = NB_TZERO;
    st->last_md = NB_NAN;
    st->since_known = NB_TZERO;
    for (i = 0; i < 5; ++i) st->fit[i] = NB_R(0.0);
    st->t_last = NB_TIME_NONE;
}

/* A = B C (3 x 3, sums in index order as a plain matrix product) */
static void mat3_mul(nb_real A[3][3], nb_real B[3][3], nb_real C[3][3]) {
    int i, j;
    for (i = 0; i < 3; ++i)
        for (j = 0; j < 3; ++j) A[i][j] = B[i][0] * C[0][j] + B[i][1] * C[1][j] + B[i][2] * C[2][j];
}

/* A = B C^T + Q */
static void mat3_mul_t_add(nb_real A[3][3], nb_real B[3][3], nb_real C[3][3], nb_real Q[3][3]) {
    int i, j;
    for (i = 0; i < 3; ++i)
        for (j = 0; j < 3; ++j) A[i][j] = (B[i][0] * C[j][0] + B[i][1] * C[j][1] + B[i][2] * C[j][2]) + Q[i][j];
}

/* Joseph-form scalar update of state i by z with variance r (DepthFilter._scalar_update) */
static void scalar_update(nb_kf2_state *st, int i, nb_real z, nb_real r) {
    nb_real k[3], ikh[3][3], T[3][3], R[3][3], inno;
    const nb_real s = st->P[i][i] + r;
    int a, b;
    for (a = 0; a < 3; ++a) k[a] = st->P[a][i] / s;
    inno = z - st->x[i];
    for (a = 0; a < 3; ++a) st->x[a] = st->x[a] + k[a] * inno;
    for (a = 0; a < 3; ++a)
        for (b = 0; b < 3; ++b) ikh[a][b] = a == b ? NB_R(1.0) : NB_R(0.0);
    for (a = 0; a < 3; ++a) ikh[a][i] -= k[a];
    for (a = 0; a < 3; ++a)
        for (b = 0; b < 3; ++b) R[a][b] = r * (k[a] * k[b]);
    mat3_mul(T, ikh, st->P);
    mat3_mul_t_add(st->P, T, ikh, R);
}

/* DepthFilter._depth_tracking */
static void depth_tracking(nb_kf2_state *st, nb_real md_known, nb_time dt, int at_rest, nb_real *md, nb_real *rop) {
    const int known = nb_isfinite(md_known);
    if (!st->have_depth) {
        st->have_depth = 1;
        st->anchor_md = st->last_md = md_known;
        st->drill_time = st->since_known = NB_TZERO;
        st->fit[0] = st->fit[1] = st->fit[2] = st->fit[3] = st->fit[4] = NB_R(0.0);
        st->x[0] = md_known;
        st->x[1] = NB_R(0.0);
        st->x[2] = NB_R(0.0);
    }
    if (known) {
        /* least-squares slope of the known depths against drilling time since the anchor */
        nb_real *f = st->fit;
        const nb_real tt = nb_tsec(st->drill_time), dd = md_known - st->anchor_md;
        f[0] += NB_R(1.0);
        f[1] += tt;
        f[2] += dd;
        f[3] += tt * tt;
        f[4] += tt * dd;
        if (nb_tge(st->drill_time, st->s.rop_window_s)) {
            const nb_real n = f[0], st_ = f[1], sd = f[2], stt = f[3], std_ = f[4];
            const nb_real den = n * stt - st_ * st_;
            if (den > NB_R(0.0)) {
                const nb_real rate = (n * std_ - st_ * sd) / den;
                st->x[1] = py_min(py_max(rate, NB_R(0.0)), st->s.max_rop_m_per_h / NB_R(3600.0));
            }
            st->anchor_md = md_known;
            st->drill_time = NB_TZERO;
            f[0] = NB_R(1.0);
            f[1] = f[2] = f[3] = f[4] = NB_R(0.0);
        }
        st->last_md = md_known;
        st->since_known = NB_TZERO;
    } else if (!at_rest) {
        st->since_known += nb_tmax0(dt);
    }
    st->x[0] = known ? md_known : st->last_md + st->x[1] * nb_tsec(st->since_known);
    st->x[2] = NB_R(0.0);
    *md = st->x[0];
    *rop = at_rest ? NB_R(0.0) : st->x[1];
}

void nb_kf2_step(nb_kf2_state *st, nb_time dt_s, nb_real a_axial, nb_real accel_var, nb_real md_known, int at_rest,
                 nb_real *md, nb_real *rop) {
    const nb_kf2_settings *s = &st->s;
    const nb_real h_prev = st->x[0];
    nb_real dt, vmax;
    if (at_rest) {
        /* a survey stop: the filter is frozen (no propagation, no acceleration update), so
         * the rate learnt from the depth jump between two stops survives it */
        dt_s = NB_TZERO;
    }
    /* the clocks in nb_time (max(dt, 0) as Python's max: a NaN dt is kept) */
    if (!at_rest) st->drill_time += nb_tmax0(dt_s);
    dt = nb_tsec(dt_s);
    if (nb_isfinite(md_known) || st->have_depth) {
        depth_tracking(st, md_known, dt_s, at_rest, md, rop);
        return;
    }
    if (dt > NB_R(0.0)) {
        nb_real F[3][3] = {{NB_R(1.0), NB_R(0.0), NB_R(0.0)}, {NB_R(0.0), NB_R(1.0), NB_R(0.0)},
                           {NB_R(0.0), NB_R(0.0), NB_R(1.0)}};
        nb_real q[3][3], T[3][3], x0, x1, x2, j2, walk, dt2, dt3, dt4, decay;
        int i;
        F[0][1] = dt;
        F[0][2] = NB_R(0.5) * dt * dt;
        F[1][2] = dt;
        x0 = st->x[0];
        x1 = st->x[1];
        x2 = st->x[2];
        st->x[0] = F[0][0] * x0 + F[0][1] * x1 + F[0][2] * x2;
        st->x[1] = F[1][0] * x0 + F[1][1] * x1 + F[1][2] * x2;
        st->x[2] = F[2][0] * x0 + F[2][1] * x1 + F[2][2] * x2;
        /* white-jerk process noise plus a random walk of the rate of penetration */
        j2 = s->jerk_sigma * s->jerk_sigma;
        walk = s->rop_walk_m_per_h_per_sqrt_s / NB_R(3600.0);
        /* the powers as products, in the order DepthFilter.update forms them (no pow call) */
        dt2 = dt * dt;
        dt3 = dt2 * dt;
        dt4 = dt3 * dt;
        q[0][0] = j2 * (dt4 * dt) / NB_R(20.0);
        q[0][1] = q[1][0] = j2 * dt4 / NB_R(8.0);
        q[0][2] = q[2][0] = j2 * dt3 / NB_R(6.0);
        q[1][1] = j2 * dt3 / NB_R(3.0) + (walk * walk) * dt;
        q[1][2] = q[2][1] = j2 * dt2 / NB_R(2.0);
        q[2][2] = j2 * dt;
        mat3_mul(T, F, st->P);
        mat3_mul_t_add(st->P, T, F, q);
        /* Gauss-Markov acceleration: relaxes to zero */
        decay = nb_exp(-dt / s->accel_decay_s);
        st->x[2] *= decay;
        for (i = 0; i < 3; ++i) st->P[2][i] *= decay;
        for (i = 0; i < 3; ++i) st->P[i][2] *= decay;
    }
    if (!at_rest && nb_isfinite(a_axial)) {
        /* only until a depth is known (then the depth tracking wins) */
        const nb_real var = s->have_accel_sigma ? s->accel_sigma_ms2 * s->accel_sigma_ms2
                                                : py_max(accel_var, NB_R(1e-6));
        scalar_update(st, 2, a_axial, var);
    }
    /* keep it physical */
    vmax = s->max_rop_m_per_h / NB_R(3600.0);
    if (st->x[1] < NB_R(0.0))
        st->x[1] = NB_R(0.0);
    else if (st->x[1] > vmax)
        st->x[1] = vmax;
    if (!nb_isfinite(md_known)) {
        /* without a known depth the depth only advances, at most vmax dt per step */
        const nb_real step = st->x[0] - h_prev;
        st->x[0] = h_prev + py_min(py_max(step, NB_R(0.0)), vmax * py_max(dt, NB_R(0.0)));
    }
    *md = st->x[0];
    *rop = at_rest ? NB_R(0.0) : st->x[1];
}

void nb_kf2_batch(nb_kf2_state *st, long n, const nb_stamp *time, const nb_real *a_axial, const nb_real *accel_var,
                  nb_real accel_var_all, const nb_real *md_known, const unsigned char *at_rest, nb_real *md,
                  nb_real *rop) {
    long k;
    nb_time prev;
    if (n <= 0) return;
    /* a later chunk continues from the previous chunk's last time, so chunks equal one batch */
    prev = nb_time_set(st->t_last) ? st->t_last : nb_time_of(time[0]);
    st->t_last = nb_time_of(time[n - 1]);
    for (k = 0; k < n; ++k) {
        const nb_time tk = nb_time_of(time[k]);
        const nb_time dt = nb_tsub(tk, prev);
        prev = tk;
        nb_kf2_step(st, dt, a_axial[k], accel_var ? accel_var[k] : accel_var_all, md_known ? md_known[k] : NB_NAN,
                    at_rest ? at_rest[k] != 0 : 0, md + k, rop + k);
    }
}
