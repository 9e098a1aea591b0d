/*
 * nb_m3.c: M3, rotation-speed compensation of the radial accelerometers (see nb_m3.h; the
 * reference is nearbit.fusion.rotation.RotationCompensator).
 */
#include "nb_m3.h"

void nb_m3_init(nb_m3_state *st, const nb_m3_settings *settings) {
    const nb_m3_settings d = NB_M3_SETTINGS_DEFAULT;
    st->s = settings ? *settings : d;
    st->omega = NB_NAN;
    st->omega_dot = NB_R(0.0);
    st->t_last = NB_TIME_NONE;
}

int nb_m3_active(const nb_m3_state *st) {
    return st->s.offset_m[0] != NB_R(0.0) || st->s.offset_m[1] != NB_R(0.0);
}

void nb_m3_step(nb_m3_state *st, const nb_real acc[3], const nb_real gyr[3], nb_real dt, nb_real out[3]) {
    const nb_real wz = gyr[2];
    const nb_real rx = st->s.offset_m[0], ry = st->s.offset_m[1];
    nb_real w2;
    if (!nb_isfinite(wz)) {
        out[0] = acc[0];
        out[1] = acc[1];
        out[2] = acc[2];
        return;
    }
    if (!nb_isfinite(st->omega)) {
        st->omega = wz;
        st->omega_dot = NB_R(0.0);
    } else {
        /* critically damped alpha-beta tracker with time constant tc: poles at exp(-dt/tc) */
        const nb_real p = nb_exp(-dt / st->s.rate_tracker_tc_s);
        const nb_real alpha = NB_R(1.0) - p * p;
        const nb_real beta = ((NB_R(1.0) - p) * (NB_R(1.0) - p)) / dt;
        const nb_real pred = st->omega + st->omega_dot * dt;
        const nb_real resid = wz - pred;
        st->omega = pred + alpha * resid;
        st->omega_dot = st->omega_dot + beta * resid;
    }
    w2 = wz * wz;
    out[0] = acc[0] - w2 * rx - st->omega_dot * ry;
    out[1] = acc[1] - w2 * ry + st->omega_dot * rx;
    out[2] = acc[2];
}

void nb_m3_batch(nb_m3_state *st, long n, const nb_stamp *time, const nb_real *acc, const nb_real *gyr,
                 nb_real *out) {
    long k;
    nb_time prev;
    if (out != acc)
        for (k = 0; k < 3 * n; ++k) out[k] = acc[k];
    if (!nb_m3_active(st) || n <= 0) return;
    /* a later chunk continues from the previous chunk's last time, so chunks equal one batch */
    if (nb_time_set(st->t_last)) {
        prev = st->t_last;
    } else {
        const nb_time t0 = nb_time_of(time[0]);
        prev = nb_tsub(t0, n > 1 ? nb_tsub(nb_time_of(time[1]), t0) : NB_TIME_ONE);
    }
    st->t_last = nb_time_of(time[n - 1]);
    for (k = 0; k < n; ++k) {
        const nb_time tk = nb_time_of(time[k]);
        const nb_real dt = nb_tdiff(tk, prev);
        prev = tk;
        nb_m3_step(st, acc + 3 * k, gyr + 3 * k, dt, out + 3 * k);
    }
}
