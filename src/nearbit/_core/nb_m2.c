/*
 * nb_m2.c: M2, fluxgate-assisted prediction and correction of the accelerometers (see
 * nb_m2.h; the reference is nearbit.fusion.accel_assist.FluxgateAssistedAccel).
 */
#include "nb_m2.h"

int nb_m2_settings_valid(const nb_m2_settings *s) {
    return s->form >= NB_M2_GYRO && s->form <= NB_M2_OFF && s->gain > NB_R(0.0) && s->gain <= NB_R(1.0) &&
           s->gyro_step_weight >= NB_R(0.0) && s->gyro_step_weight <= NB_R(1.0);
}

void nb_m2_init(nb_m2_state *st, const nb_m2_settings *settings) {
    const nb_m2_settings d = NB_M2_SETTINGS_DEFAULT;
    int i;
    st->s = settings ? *settings : d;
    for (i = 0; i < 3; ++i) {
        st->g[i] = NB_NAN;
        st->b_prev[i] = NB_NAN;
        st->w_prev[i] = NB_NAN;
    }
    st->t_last = NB_TIME_NONE;
}

void nb_m2_reset(nb_m2_state *st) {
    int i;
    for (i = 0; i < 3; ++i) {
        st->g[i] = NB_NAN;
        st->b_prev[i] = NB_NAN;
    }
}

static int finite3(const nb_real v[3]) {
    return nb_isfinite(v[0]) && nb_isfinite(v[1]) && nb_isfinite(v[2]);
}

/* Exp([v x]) x (Rodrigues), v a rotation vector (rad); accel_assist._rotate */
static void rotate(const nb_real v[3], const nb_real x[3], nb_real out[3]) {
    const nb_real vx = v[0], vy = v[1], vz = v[2];
    const nb_real x0 = x[0], x1 = x[1], x2 = x[2];
    const nb_real a = nb_sqrt(vx * vx + vy * vy + vz * vz);
    const nb_real cx = vy * x2 - vz * x1, cy = vz * x0 - vx * x2, cz = vx * x1 - vy * x0; /* v x x */
    nb_real s1, c1, d;
    if (a < NB_R(1e-12)) {
        out[0] = x0 + cx;
        out[1] = x1 + cy;
        out[2] = x2 + cz;
        return;
    }
    s1 = nb_sin(a) / a;
    c1 = (NB_R(1.0) - nb_cos(a)) / (a * a);
    /* v x (v x x) = v (v.x) - x |v|^2 */
    d = vx * x0 + vy * x1 + vz * x2;
    out[0] = x0 + s1 * cx + c1 * (vx * d - x0 * a * a);
    out[1] = x1 + s1 * cy + c1 * (vy * d - x1 * a * a);
    out[2] = x2 + s1 * cz + c1 * (vz * d - x2 * a * a);
}

void nb_m2_step(nb_m2_state *st, const nb_real acc[3], const nb_real mag[3], const nb_real gyr[3], nb_real dt,
                nb_real out[3]) {
    const int gyro = st->s.form == NB_M2_GYRO;
    const nb_real k = st->s.gain;
    nb_real w[3], wp[3], px, py, pz;
    nb_real *g = st->g, *bp = st->b_prev;
    int i, usable, step_ok = 0;
    if (gyro) {
        for (i = 0; i < 3; ++i) {
            w[i] = gyr ? gyr[i] : NB_NAN;
            wp[i] = st->w_prev[i];
            st->w_prev[i] = w[i];
        }
        step_ok = finite3(w) && finite3(wp) && dt > NB_R(0.0);
        usable = finite3(acc);
    } else {
        usable = finite3(acc) && finite3(mag);
    }
    if (st->s.form == NB_M2_OFF || !usable) {
        out[0] = acc[0];
        out[1] = acc[1];
        out[2] = acc[2];
        if (!usable) nb_m2_reset(st);
        return;
    }
    if (gyro && !step_ok) nb_m2_reset(st);
    if (!nb_isfinite(g[0])) {
        for (i = 0; i < 3; ++i) {
            g[i] = acc[i];
            bp[i] = mag[i];
            out[i] = acc[i];
        }
        return;
    }
    if (gyro) {
        nb_real v[3], p[3];
        const nb_real a = st->s.gyro_step_weight, b = NB_R(1.0) - a;
        for (i = 0; i < 3; ++i) v[i] = (-(a * w[i] + b * wp[i])) * dt;
        rotate(v, g, p);
        for (i = 0; i < 3; ++i) {
            g[i] = p[i] + k * (acc[i] - p[i]);
            out[i] = g[i];
        }
        return;
    }
    if (st->s.form == NB_M2_ROTATION) {
        const nb_real d = nb_atan2(mag[1], mag[0]) - nb_atan2(bp[1], bp[0]);
        const nb_real c = nb_cos(d), s = nb_sin(d);
        px = c * g[0] - s * g[1];
        py = s * g[0] + c * g[1];
    } else { /* NB_M2_PAPER */
        px = nb_fabs(bp[0]) >= st->s.paper_min_ut ? g[0] * mag[0] / bp[0] : acc[0];
        py = nb_fabs(bp[1]) >= st->s.paper_min_ut ? g[1] * mag[1] / bp[1] : acc[1];
    }
    pz = g[2];
    g[0] = px + k * (acc[0] - px);
    g[1] = py + k * (acc[1] - py);
    g[2] = pz + k * (acc[2] - pz);
    for (i = 0; i < 3; ++i) {
        bp[i] = mag[i];
        out[i] = g[i];
    }
}

int nb_m2_batch(nb_m2_state *st, long n, const nb_real *acc, const nb_real *mag, const nb_real *gyr,
                const nb_stamp *time, nb_real *out) {
    long i;
    nb_time t_prev;
    if ((st->s.form == NB_M2_GYRO && (gyr == 0 || time == 0)) || (gyr != 0 && time == 0)) return -1;
    t_prev = st->t_last;
    for (i = 0; i < n; ++i) {
        nb_real dt;
        nb_time ti;
        if (gyr == 0) {
            nb_m2_step(st, acc + 3 * i, mag + 3 * i, 0, NB_R(0.0), out + 3 * i);
            continue;
        }
        ti = nb_time_of(time[i]);
        dt = nb_time_set(t_prev) ? nb_tdiff(ti, t_prev) : NB_R(0.0);
        t_prev = ti;
        nb_m2_step(st, acc + 3 * i, mag + 3 * i, gyr + 3 * i, dt, out + 3 * i);
    }
    st->t_last = t_prev;
    return 0;
}
