/*
 * nb_chain.c: the whole real-time chain (see nb_chain.h); the reference is
 * nearbit.fusion.pipeline.PaperPipeline.batch with nearbit.api's screen before it.
 */
#include "nb_chain.h"

#include <math.h>

/* np.degrees: x * (180 / pi) */
#define NB_R2D (NB_R(180.0) / NB_PI)

static const char *const status_names[NB_CHAIN_NSTATUS] = {
    "nan_reading", "saturated", "time_gap",       "outlier",     "warm_up",      "predicted",
    "mag_disturbed", "no_heading", "near_vertical", "along_field", "trajectory_lag", "mag_dead_axis"};

const char *nb_chain_status_name(int bit) {
    return (bit >= 0 && bit < NB_CHAIN_NSTATUS) ? status_names[bit] : "";
}

void nb_chain_init(nb_chain_state *st, const nb_chain_settings *settings) {
    static const nb_chain_settings defaults = NB_CHAIN_SETTINGS_DEFAULT;
    const nb_chain_settings *s = settings ? settings : &defaults;
    nb_m3_settings m3 = s->m3;
#ifdef NB_SINGLE
    const nb_kf1_settings *kf1 = &s->kf1; /* read only: the dip sigma goes into KF1's tuning */
#else
    nb_kf1_settings kf1 = s->kf1;
#endif
    nb_real m_n[3];
#ifdef NB_SINGLE
    nb_real dip_sigma_deg;
#endif
    int i;

    st->total = NB_RD(s->total_ut);
    st->g = NB_RD(s->gravity);
    nb_m8_init(&st->m8, &s->m8, st->total);
    m3.offset_m[0] = NB_RD(s->accel_offset_m[0]);
    m3.offset_m[1] = NB_RD(s->accel_offset_m[1]);
    nb_m3_init(&st->m3, &m3);
    nb_m2_init(&st->m2, &s->m2);
    /* PaperPipeline.__init__: the reference's dip sigma (if it says one), and the triads'
     * misalignment on top: hypot(dip sigma, mag_misalignment_deg) */
#ifdef NB_SINGLE
    const nb_real dip_sigma = nb_isfinite(NB_RD(s->dip_sigma_deg)) ? NB_RD(s->dip_sigma_deg)
                                                                     : NB_RD(kf1->mag_dip_sigma_deg);
#else
    if (isfinite(s->dip_sigma_deg)) kf1.mag_dip_sigma_deg = s->dip_sigma_deg;
#endif
    /* ReferenceField.ned_ut: F (cos t cos d, cos t sin d, sin t), t, d = radians(dip, decl).
     * The double build computes these in double, as the reference does. The single build
     * computes them once in float: double cos, sin and hypot would link a double libm (about
     * 6.7 KB on a Cortex-M4F) for three lines. It uses only cosf and sqrtf, which the stages
     * call anyway: sin x = cos(pi/2 - x), absolute error up to about 1e-7 (the float pi/2 is
     * pi/2 + 4.4e-8: sin 0 comes out -4.4e-8), i.e. a few 1e-6 uT of the field, the float
     * rounding of its components; and the hypot of two sigmas in degrees as sqrt(a^2 + b^2)
     * (no overflow to guard against). Every double setting is first rounded to float
     * (NB_RD, integer operations: no double arithmetic in the single build, which would be
     * soft-float), the arithmetic on them in float; KF1's dip sigma is set in its tuning after
     * nb_kf1_init (its settings record is double). */
#ifdef NB_SINGLE
    {
        const nb_real a = dip_sigma, b = NB_RD(s->mag_misalignment_deg);
        const nb_real total = NB_RD(s->total_ut);
        const nb_real dip = NB_RD(s->dip_deg) * (NB_PI / NB_R(180.0));
        const nb_real dec = NB_RD(s->declination_deg) * (NB_PI / NB_R(180.0));
        const nb_real cos_dip = nb_cos(dip);
        dip_sigma_deg = nb_sqrt(a * a + b * b);
        m_n[0] = total * (cos_dip * nb_cos(dec));
        m_n[1] = total * (cos_dip * nb_cos(NB_PI / NB_R(2.0) - dec));
        m_n[2] = total * nb_cos(NB_PI / NB_R(2.0) - dip);
        st->declination = dec;
    }
#else
    kf1.mag_dip_sigma_deg = hypot(kf1.mag_dip_sigma_deg, s->mag_misalignment_deg);
    {
        const double dip = s->dip_deg * (3.14159265358979323846 / 180.0);
        const double dec = s->declination_deg * (3.14159265358979323846 / 180.0);
        m_n[0] = s->total_ut * (cos(dip) * cos(dec));
        m_n[1] = s->total_ut * (cos(dip) * sin(dec));
        m_n[2] = s->total_ut * sin(dip);
        st->declination = dec;
    }
#endif
    for (i = 0; i < 3; ++i) st->m_n[i] = m_n[i];
#ifdef NB_SINGLE
    nb_kf1_init(&st->kf1, kf1, m_n, st->g);
    st->kf1.s.mag_dip_sigma_deg = dip_sigma_deg;
#else
    nb_kf1_init(&st->kf1, &kf1, m_n, st->g);
#endif
    nb_kf2_init(&st->kf2, &s->kf2);
    nb_stations_init(&st->stations, &s->kf3);
    nb_toolface_init(&st->toolface, &s->toolface, NB_RD(s->dip_deg));
#ifdef NB_SINGLE
    {
        const nb_real rv = NB_RD(s->rest_vibration_g) * st->g;
        st->tilt_floor = NB_RD(s->accel_bias_ms2) / st->g;
        st->heading_floor = NB_RD(s->mag_misalignment_deg) * (nb_real)(3.14159265358979323846 / 180.0);
        st->rest_var3 = NB_R(3.0) * (rv * rv);
        st->gross_acc = (nb_real)NB_CHAIN_GROSS_ACC_G * st->g;
        st->gross_mag = (nb_real)NB_CHAIN_GROSS_MAG_FACTOR * st->total;
    }
#else
    st->tilt_floor = (nb_real)(s->accel_bias_ms2 / s->gravity);
    st->heading_floor = (nb_real)(s->mag_misalignment_deg * (3.14159265358979323846 / 180.0));
    st->rest_var3 = (nb_real)(3.0 * ((s->rest_vibration_g * s->gravity) * (s->rest_vibration_g * s->gravity)));
    st->gross_acc = (nb_real)(NB_CHAIN_GROSS_ACC_G * s->gravity);
    st->gross_mag = (nb_real)(NB_CHAIN_GROSS_MAG_FACTOR * s->total_ut);
#endif
    st->rest_rpm = NB_RD(s->rest_rpm);
    st->reopen_thr = NB_RD(s->reopen_correction_ut);
    st->min_rpm = s->m8.min_rpm;
    for (i = 0; i < 4; ++i) st->corr_prev[i] = NB_NAN;
    st->t_prev = NB_TIME_NONE;
    st->have_corr_prev = 0;
    st->md_known_ever = 0;
    st->use_kf3 = s->use_kf3 != 0;
    st->screen = s->screen != 0;
    st->m8_off = s->m8.method == NB_M8_OFF;
    st->m3_active = nb_m3_active(&st->m3);
}

static int finite3(const nb_real v[3]) { return nb_isfinite(v[0]) && nb_isfinite(v[1]) && nb_isfinite(v[2]); }

static void set_nan3(nb_real v[3]) { v[0] = v[1] = v[2] = NB_NAN; }

/* sqrt(sum of squares), as numpy's row norm (summed left to right) */
static nb_real norm3(const nb_real v[3]) { return nb_sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]); }

static int zero3(const nb_real v[3]) { return v[0] == NB_R(0.0) && v[1] == NB_R(0.0) && v[2] == NB_R(0.0); }

/* formulas.wrap_deg: [0, 360) */
static nb_real wrap_deg(nb_real a) {
    nb_real o = nb_mod(a, NB_R(360.0));
    return o >= NB_R(360.0) ? NB_R(0.0) : o;
}

/* |w| in rpm, as the reference writes it: abs(w) * 60 / 2 pi */
static nb_real rpm_of(nb_real w) { return nb_fabs(w) * NB_R(60.0) / NB_TWO_PI; }

/* NB_STAGE_MARK(k): the end of stage k of nb_chain_step (0 screen (+ _usable, dt), 1 M8, 2 M3,
 * 3 M2, 4 _mag_state, 5 KF1 (update + readers), 6 KF1's angles, 7 their sigma, 8 KF2, 9 KF3,
 * 10 M7 + status + the row). A build may define it to time the stages (the firmware's per-stage
 * build: firmware/fw_stages.h reads SysTick); otherwise the marks vanish. */
#ifndef NB_STAGE_MARK
#define NB_STAGE_MARK(id) ((void)0)
#endif

void nb_chain_step(nb_chain_state *st, const nb_chain_sample *in, nb_chain_row *out) {
    nb_real acc[3], mag[3], gyr[3], mag_c[3], mag_k1[3], acc_c[3], acc_a[3];
    nb_real corr[4], q[4], p3[9], vib[3], a4[4], sig[4];
    nb_real inc1, azi1, gtf1, mtf1, inc3, azi3, gtf, mtf, azi, md_est, rop, md_out, wz, a_ax, vsum, v;
    const nb_time t = nb_time_of(in->t);
    nb_time dt;
    nb_real dtr;
    uint32_t flags = in->flags, status;
    int i, valid, dead, gap, trusted, reopen, have, k1, no_heading, vertical = 0, along = 0, lag, rest;

    for (i = 0; i < 3; ++i) {
        acc[i] = in->acc[i];
        mag[i] = in->mag[i];
        gyr[i] = in->gyr[i];
    }
    /* api._flag_nonfinite and api.flag_gross_errors (a row already flagged an outlier has
     * been screened: left as it is) */
    if (st->screen && !(flags & NB_FLAG_OUTLIER)) {
        const int fa = finite3(acc), fm = finite3(mag), fg = finite3(gyr);
        int bad_acc, bad_mag, bad_gyr;
        if (!(fa && fm && fg)) flags |= NB_FLAG_NAN;
        bad_acc = fa && (norm3(acc) > st->gross_acc || zero3(acc));
        bad_mag = fm && (norm3(mag) > st->gross_mag || zero3(mag));
        bad_gyr = fg && (nb_fabs(gyr[0]) > (nb_real)NB_CHAIN_GROSS_GYRO_RAD_S ||
                         nb_fabs(gyr[1]) > (nb_real)NB_CHAIN_GROSS_GYRO_RAD_S ||
                         nb_fabs(gyr[2]) > (nb_real)NB_CHAIN_GROSS_GYRO_RAD_S);
        if (bad_acc) set_nan3(acc);
        if (bad_mag) set_nan3(mag);
        if (bad_gyr) set_nan3(gyr);
        if (bad_acc || bad_mag || bad_gyr) flags |= NB_FLAG_OUTLIER;
    }
    /* _usable: a row flagged NaN or saturated gives no accelerometer or fluxgate reading */
    if (flags & (NB_FLAG_NAN | NB_FLAG_SATURATED)) {
        set_nan3(acc);
        set_nan3(mag);
    }
    for (i = 0; i < 3; ++i)
        if (!nb_isfinite(gyr[i])) gyr[i] = NB_NAN;
    gap = (flags & NB_FLAG_GAP) != 0;
    wz = gyr[2];
    /* every stage's batch: dt = t - t_prev, 0 on the first row */
    dt = nb_time_set(st->t_prev) ? nb_tsub(t, st->t_prev) : NB_TZERO;
    dtr = nb_tsec(dt);
    NB_STAGE_MARK(0);

    /* M8, then no fluxgates for M2 and KF1 while a radial axis is dead */
    nb_m8_update(&st->m8, t, mag, wz, dtr, gap, mag_c);
    valid = nb_m8_correction(&st->m8, corr);
    dead = nb_m8_dead(&st->m8) != 0;
    for (i = 0; i < 3; ++i) mag_k1[i] = dead ? NB_NAN : mag_c[i];
    NB_STAGE_MARK(1);
    /* M3 (the first row's dt is not used: the tracker starts there), M2 */
    if (st->m3_active)
        nb_m3_step(&st->m3, acc, gyr, dtr, acc_c);
    else
        for (i = 0; i < 3; ++i) acc_c[i] = acc[i];
    NB_STAGE_MARK(2);
    /* M2 carries its estimate by the rate less KF1's gyro bias so far (assist_and_attitude) */
    {
        nb_real w_m2[3];
        nb_kf1_unbiased_rate(&st->kf1, gyr, w_m2);
        nb_m2_step(&st->m2, acc_c, mag_k1, w_m2, dtr, acc_a);
    }
    NB_STAGE_MARK(3);

    /* PaperPipeline._mag_state */
    trusted = st->m8_off || valid || !(nb_isfinite(wz) && rpm_of(wz) >= st->min_rpm);
    reopen = 0;
    if (valid) {
        const nb_real *p = st->corr_prev;
        if (!st->have_corr_prev ||
            (nb_fabs(corr[0] - p[0]) + nb_fabs(corr[1] - p[1]) +
             st->total * (nb_fabs(corr[2] - p[2]) + nb_fabs(corr[3] - p[3]))) > st->reopen_thr) {
            reopen = 1;
            st->have_corr_prev = 1;
            for (i = 0; i < 4; ++i) st->corr_prev[i] = corr[i];
        }
    }
    NB_STAGE_MARK(4);

    /* KF1 */
    if (reopen) nb_kf1_reopen(&st->kf1);
    have = nb_kf1_update(&st->kf1, t, gyr, acc_a, mag_k1, acc_c, gap, trusted);
    k1 = nb_kf1_status(&st->kf1);
    if (have) {
        nb_kf1_get_q(&st->kf1, q);
        /* the attitude covariance KF1 reports (its own, and what its alignment's prior leaves out) */
        nb_kf1_attitude_covariance(&st->kf1, p3);
        nb_kf1_get_vib(&st->kf1, vib);
    } else {
        for (i = 0; i < 4; ++i) q[i] = NB_NAN;
        for (i = 0; i < 9; ++i) p3[i] = NB_NAN;
        set_nan3(vib);
    }
    NB_STAGE_MARK(5);

    /* _finish: KF1's angles and their sigma */
    nb_attitude_angles(q, st->m_n, a4);
    inc1 = a4[0];
    azi1 = a4[1];
    gtf1 = a4[2];
    mtf1 = a4[3];
    NB_STAGE_MARK(6);
    nb_angle_sigmas(q, p3, st->m_n, NB_ANGLE_SIGMAS_EPS, st->tilt_floor, st->heading_floor, sig);
    NB_STAGE_MARK(7);

    /* KF2 on a = g cos I - acc_z, at rest below rest_rpm with little vibration */
    a_ax = st->g * nb_cos(inc1) - acc_c[2];
    vsum = NB_R(0.0);
    for (i = 0; i < 3; ++i) {
        v = nb_isfinite(vib[i]) ? vib[i] : (nb_real)INFINITY;
        vsum = i ? vsum + v : v;
    }
    rest = rpm_of(wz) < st->rest_rpm && vsum < st->rest_var3;
    nb_kf2_step(&st->kf2, dt, a_ax, nb_isfinite(vib[2]) ? vib[2] : NB_R(1.0), in->md, rest, &md_est, &rop);
    if (nb_isfinite(in->md)) st->md_known_ever = 1;
    md_out = st->md_known_ever ? md_est : NB_NAN;
    NB_STAGE_MARK(8);

    /* KF3 on stations (rows without a heading give none and keep KF1's inclination) */
    no_heading = k1 == NB_KF1_NO_HEADING;
    if (!st->use_kf3) {
        inc3 = inc1;
        azi3 = azi1;
    } else {
        nb_stations_step(&st->stations, t, md_out, no_heading ? NB_NAN : inc1, azi1, sig[0], sig[1], &inc3, &azi3);
        if (no_heading) inc3 = inc1;
    }
    NB_STAGE_MARK(9);

    /* M7 */
    nb_toolface_update(&st->toolface, inc3, nb_mod(azi3 - st->declination, NB_TWO_PI), mtf1, gtf1, sig[0], &gtf,
                       &vertical, &along);
    if (no_heading) along = 0;
    if (no_heading && !vertical) gtf = gtf1;
    mtf = (along || no_heading) ? NB_NAN : mtf1;
    azi = (vertical || no_heading) ? NB_NAN : azi3;
    lag = nb_fabs(inc3 - inc1) > NB_R(3.0) * sig[0] ||
          (!vertical && !no_heading && nb_fabs(nb_mod(azi3 - azi1 + NB_PI, NB_TWO_PI) - NB_PI) > NB_R(3.0) * sig[1]);

    /* the status: flag reasons, KF1's status, the row's tests (where KF1 is ok), dead axis */
    status = flags & (NB_FLAG_NAN | NB_FLAG_SATURATED | NB_FLAG_GAP | NB_FLAG_OUTLIER);
    switch (k1) {
    case NB_KF1_OK:
        if (vertical) status |= NB_CHAIN_ST_NEAR_VERTICAL;
        if (along) status |= NB_CHAIN_ST_ALONG_FIELD;
        if (lag) status |= NB_CHAIN_ST_TRAJECTORY_LAG;
        break;
    case NB_KF1_WARM_UP: status |= NB_CHAIN_ST_WARM_UP; break;
    case NB_KF1_PREDICTED: status |= NB_CHAIN_ST_PREDICTED; break;
    case NB_KF1_MAG_DISTURBED: status |= NB_CHAIN_ST_MAG_DISTURBED; break;
    default: status |= NB_CHAIN_ST_NO_HEADING; break;
    }
    if (dead) status |= NB_CHAIN_ST_MAG_DEAD_AXIS;

    /* _Rows.columns_deg */
    out->t = in->t;
    out->inc = inc3 * NB_R2D;
    out->azi = azi * NB_R2D;
    out->gtf = gtf * NB_R2D;
    out->mtf = mtf * NB_R2D;
    out->md = md_out;
    for (i = 0; i < 4; ++i) out->sig[i] = sig[i] * NB_R2D;
    out->inc1 = inc1 * NB_R2D;
    out->azi1 = wrap_deg(azi1 * NB_R2D);
    out->gtf1 = wrap_deg(gtf1 * NB_R2D);
    out->rop = rop * NB_R(3600.0);
    for (i = 0; i < 4; ++i) out->corr[i] = corr[i];
    out->mag_corrected = valid != 0;
    out->status = status;
    out->flags = flags;
    st->t_prev = t;
    NB_STAGE_MARK(10);
}
