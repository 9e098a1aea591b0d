/*
 * driver_chain.c: the whole real-time chain (nb_chain: screen, M8, M3, M2, KF1, angles and
 * their sigma, KF2, KF3, M7) behind the harness's driver interface.
 *
 * cfg: every setting of nb_chain_settings, one double each, in the order of the table
 *      `settings` below (benchmarks/firmware.py reads this table from this file to write the
 *      stream file's header: one list, no second copy of the order). Kinds: R nb_real, D
 *      double (NaN for a Python None where the core takes NaN as None), I int32 (the string
 *      choices as the core's enums), B 0/1, OR an optional nb_real (NaN: None, i.e.
 *      have_accel_sigma = 0).
 * in:  acc[3] m/s^2, mag[3] uT, gyr[3] rad/s, md m (NaN: unknown), flags (NB_FLAG_*, a whole
 *      number in a real).
 * out: inc, azi, gtf, mtf, md, sig[4], inc1, azi1, gtf1, rop, corr[4], mag_corrected, status
 *      (NB_CHAIN_ST_*), flags (after the screen): nb_chain_row in the order of _chain.COLUMNS,
 *      then events: 1 when M8 tested a window in this step (a fit accepted or rejected), 2 when
 *      KF3 took a station (the rows of the worst cases).
 *
 * Built with -DFW_STAGES (target only) the driver runs a copy of nb_chain_step with SysTick
 * read between the stages (FW_NSTAGE more out columns: the ticks of each stage); its rows must
 * be nb_chain_step's bit for bit (the script checks that), so the copy is the core's. The copy
 * is the measurement's, not a second chain: nb_chain.c is the reference for it.
 */
#include <stddef.h>
#include <stdint.h>

#include "driver.h"
#include "nb_chain.h"

/* ------------------------------------------------------------------ the configuration */
enum { K_R, K_D, K_I, K_B, K_OR };

typedef struct {
    uint16_t off;
    uint8_t kind;
} fw_cfg_field;

#define C(member, kind) {(uint16_t)offsetof(nb_chain_settings, member), K_##kind}
/* the order of the cfg block (the script parses the C(...) lines: keep one per entry) */
static const fw_cfg_field settings[] = {
    /* [paper.magnetic] */
    C(m8.method, I),
    C(m8.radius, I),
    C(m8.revs_per_fit, R),
    C(m8.min_rpm, R),
    C(m8.window_max, I),
    C(m8.radius_tolerance, R),
    C(m8.max_residual_ut, R),
    C(m8.max_bz_change_ut, R),
    C(m8.smoothing_fits, I),
    C(m8.dead_axis_ut, R),
    /* [paper.rotation] (offset_m: the accelerometer offset below) */
    C(m3.rate_tracker_tc_s, R),
    /* [paper.accel_assist] */
    C(m2.form, I),
    C(m2.gain, R),
    C(m2.paper_min_ut, R),
    /* [paper.kf1] */
    C(kf1.gyro_noise_dps, D),
    C(kf1.gyro_bias_dps, D),
    C(kf1.gyro_bias_walk_dps_per_sqrt_s, D),
    C(kf1.accel_noise_ms2, D),
    C(kf1.mag_noise_ut, D),
    C(kf1.vibration_tc_s, D),
    C(kf1.align_s, D),
    C(kf1.align_wait_s, D),
    C(kf1.gate_sigma, D),
    C(kf1.reopen_deg, D),
    C(kf1.axial_mag_bias_ut, D),
    C(kf1.rephase_deg, D),
    C(kf1.align_target_deg, D),
    C(kf1.align_max_s, D),
    C(kf1.mag_total_tol_ut, D),
    C(kf1.mag_dip_tol_deg, D),
    C(kf1.mag_gate_sigma, D),
    C(kf1.mag_test_tc_s, D),
    C(kf1.mag_return_s, D),
    C(kf1.mag_reacquire_s, D),
    C(kf1.axial_refit_s, D),
    C(kf1.axial_bias_min_obs, D),
    C(kf1.mag_dip_sigma_deg, D),
    C(kf1.mag_sharpens_inclination, D),
    /* [paper.kf2] */
    C(kf2.accel_sigma_ms2, OR),
    C(kf2.jerk_sigma, R),
    C(kf2.max_rop_m_per_h, R),
    C(kf2.rop_walk_m_per_h_per_sqrt_s, R),
    C(kf2.start_md_m, R),
    C(kf2.accel_decay_s, R),
    C(kf2.rop_window_s, R),
    /* [paper.kf3] */
    C(kf3.station_spacing_m, R),
    C(kf3.station_spacing_s, R),
    C(kf3.curvature_sigma_deg_per_30m, R),
    C(kf3.curvature_sigma_deg_per_s, R),
    C(kf3.min_measurement_sigma_deg, R),
    /* [paper.toolface] */
    C(toolface.vertical_inc_deg, R),
    C(toolface.along_field_deg, R),
    /* [paper] */
    C(rest_rpm, D),
    C(rest_vibration_g, D),
    C(reopen_correction_ut, D),
    C(accel_bias_ms2, D),
    C(mag_misalignment_deg, D),
    C(use_kf3, B),
    /* the run: screen, reference field, accelerometer offset */
    C(screen, B),
    C(total_ut, D),
    C(dip_deg, D),
    C(declination_deg, D),
    C(gravity, D),
    C(dip_sigma_deg, D),
    C(accel_offset_m[0], D),
    C(accel_offset_m[1], D),
};
#undef C

#define FW_NCFG ((int)(sizeof settings / sizeof settings[0]))
#define FW_NOUT_ROW 21

#ifdef FW_STAGES
#define FW_NSTAGE 11
#else
#define FW_NSTAGE 0
#endif

const char fw_name[] = "chain";
const int fw_n_cfg = FW_NCFG;
const int fw_n_in = 11;
const int fw_n_out = FW_NOUT_ROW + FW_NSTAGE;
const unsigned fw_state_bytes = (unsigned)sizeof(nb_chain_state);

static nb_chain_state chain; /* the harness's one instance (a firmware has it statically) */

int fw_init(const double cfg[]) {
    nb_chain_settings s;
    char *z = (char *)&s;
    unsigned k;
    int i;
    /* every field comes from cfg (m3.offset_m: nb_chain_init takes accel_offset_m): no copy of
     * the defaults in the image */
    for (k = 0; k < sizeof s; ++k) z[k] = 0;
    for (i = 0; i < FW_NCFG; ++i) {
        char *p = (char *)&s + settings[i].off;
        const double x = cfg[i];
        switch (settings[i].kind) {
        case K_R: *(nb_real *)p = (nb_real)x; break;
        case K_D: *(double *)p = x; break;
        case K_I:
            if (!(x >= -2147483647.0 && x <= 2147483647.0)) return 1;
            *(int32_t *)p = (int32_t)x;
            break;
        case K_B: *(int32_t *)p = x != 0.0; break;
        default: /* K_OR: kf2.accel_sigma_ms2 */
            s.kf2.have_accel_sigma = x == x;
            *(nb_real *)p = x == x ? (nb_real)x : NB_R(0.0);
            break;
        }
    }
    if (!nb_m2_settings_valid(&s.m2) || !(s.total_ut > 0.0) || !(s.gravity > 0.0) || s.dip_deg != s.dip_deg)
        return 1;
    nb_chain_init(&chain, &s);
    return 0;
}

/* ------------------------------------------------------------------ the per-stage copy */
#ifdef FW_STAGES
#ifndef FW_TARGET
#error "FW_STAGES reads the target's SysTick"
#endif
#define SYST_CVR (*(volatile uint32_t *)0xE000E018u)
/* the ticks since the last mark into stage k (SysTick counts down, 24 bits) */
#define MARK(k)                                                    \
    do {                                                           \
        uint32_t now_;                                             \
        __asm__ volatile("" ::: "memory");                         \
        now_ = SYST_CVR;                                           \
        tk[k] += (prev_ - now_) & 0xFFFFFFu;                       \
        prev_ = now_;                                              \
        __asm__ volatile("" ::: "memory");                         \
    } while (0)

/* nb_chain.c's helpers, as they are there */
#define NB_R2D (NB_R(180.0) / NB_PI)
static int finite3(const nb_real v[3]) { return nb_isfinite(v[0]) && nb_isfinite(v[1]) && nb_isfinite(v[2]); }
static void set_nan3(nb_real v[3]) { v[0] = v[1] = v[2] = NB_NAN; }
static nb_real norm3(const nb_real v[3]) { return nb_sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]); }
static int zero3(const nb_real v[3]) { return v[0] == NB_R(0.0) && v[1] == NB_R(0.0) && v[2] == NB_R(0.0); }
static nb_real wrap_deg(nb_real a) {
    nb_real o = nb_mod(a, NB_R(360.0));
    return o >= NB_R(360.0) ? NB_R(0.0) : o;
}
static nb_real rpm_of(nb_real w) { return nb_fabs(w) * NB_R(60.0) / NB_TWO_PI; }

/* nb_chain_step, operation by operation, with the marks: stages 0 screen (+ _usable, dt),
 * 1 M8, 2 M3, 3 M2, 4 _mag_state, 5 KF1 (update + readers), 6 KF1's angles, 7 their sigma,
 * 8 KF2, 9 KF3, 10 M7 + status + the row */
static void step_stages(nb_chain_state *st, const nb_chain_sample *in, nb_chain_row *out, uint32_t tk[FW_NSTAGE]) {
    nb_real acc[3], mag[3], gyr[3], mag_c[3], mag_k1[3], acc_c[3], acc_a[3];
    nb_real corr[4], q[4], p3[9], vib[3], a4[4], sig[4];
    nb_real inc1, azi1, gtf1, mtf1, inc3, azi3, gtf, mtf, azi, md_est, rop, md_out, wz, a_ax, vsum, v;
    const nb_time t = in->t;
    nb_time dt;
    uint32_t flags = in->flags, status, prev_;
    int i, j, valid, dead, gap, trusted, reopen, have, k1, no_heading, vertical = 0, along = 0, lag, rest;

    for (i = 0; i < FW_NSTAGE; ++i) tk[i] = 0u;
    prev_ = SYST_CVR;
    for (i = 0; i < 3; ++i) {
        acc[i] = in->acc[i];
        mag[i] = in->mag[i];
        gyr[i] = in->gyr[i];
    }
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
    if (flags & (NB_FLAG_NAN | NB_FLAG_SATURATED)) {
        set_nan3(acc);
        set_nan3(mag);
    }
    for (i = 0; i < 3; ++i)
        if (!nb_isfinite(gyr[i])) gyr[i] = NB_NAN;
    gap = (flags & NB_FLAG_GAP) != 0;
    wz = gyr[2];
    dt = nb_isfinite(st->t_prev) ? t - st->t_prev : 0.0;
    MARK(0);

    nb_m8_update(&st->m8, t, mag, wz, (nb_real)dt, gap, mag_c);
    valid = nb_m8_correction(&st->m8, corr);
    dead = nb_m8_dead(&st->m8) != 0;
    for (i = 0; i < 3; ++i) mag_k1[i] = dead ? NB_NAN : mag_c[i];
    MARK(1);
    if (st->m3_active)
        nb_m3_step(&st->m3, acc, gyr, (nb_real)dt, acc_c);
    else
        for (i = 0; i < 3; ++i) acc_c[i] = acc[i];
    MARK(2);
    nb_m2_step(&st->m2, acc_c, mag_k1, gyr, (nb_real)dt, acc_a);
    MARK(3);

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
    MARK(4);

    if (reopen) nb_kf1_reopen(&st->kf1);
    have = nb_kf1_update(&st->kf1, t, gyr, acc_a, mag_k1, acc_c, gap, trusted);
    k1 = nb_kf1_status(&st->kf1);
    if (have) {
        nb_kf1_get_q(&st->kf1, q);
        for (i = 0; i < 3; ++i)
            for (j = 0; j < 3; ++j) p3[3 * i + j] = st->kf1.P[i][j];
        nb_kf1_get_vib(&st->kf1, vib);
    } else {
        for (i = 0; i < 4; ++i) q[i] = NB_NAN;
        for (i = 0; i < 9; ++i) p3[i] = NB_NAN;
        set_nan3(vib);
    }
    MARK(5);

    nb_attitude_angles(q, st->m_n, a4);
    inc1 = a4[0];
    azi1 = a4[1];
    gtf1 = a4[2];
    mtf1 = a4[3];
    MARK(6);
    nb_angle_sigmas(q, p3, st->m_n, NB_ANGLE_SIGMAS_EPS, st->tilt_floor, sig);
    MARK(7);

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
    MARK(8);

    no_heading = k1 == NB_KF1_NO_HEADING;
    if (!st->use_kf3) {
        inc3 = inc1;
        azi3 = azi1;
    } else {
        nb_stations_step(&st->stations, t, md_out, no_heading ? NB_NAN : inc1, azi1, sig[0], sig[1], &inc3, &azi3);
        if (no_heading) inc3 = inc1;
    }
    MARK(9);

    nb_toolface_update(&st->toolface, inc3, nb_mod(azi3 - st->declination, NB_TWO_PI), mtf1, gtf1, sig[0], &gtf,
                       &vertical, &along);
    if (no_heading) along = 0;
    if (no_heading && !vertical) gtf = gtf1;
    mtf = (along || no_heading) ? NB_NAN : mtf1;
    azi = (vertical || no_heading) ? NB_NAN : azi3;
    lag = nb_fabs(inc3 - inc1) > NB_R(3.0) * sig[0] ||
          (!vertical && !no_heading && nb_fabs(nb_mod(azi3 - azi1 + NB_PI, NB_TWO_PI) - NB_PI) > NB_R(3.0) * sig[1]);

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

    out->t = t;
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
    MARK(10);
}
#endif /* FW_STAGES */

/* ------------------------------------------------------------------ one row */
static int32_t m8_tests(const nb_chain_state *c) { return c->m8.n_fits + c->m8.n_rejected; }
static int32_t stations(const nb_chain_state *c) {
    return c->stations.ukf_depth.n_stations + c->stations.ukf_time.n_stations;
}

void fw_step(nb_time t, const nb_real in[], nb_real out[]) {
    nb_chain_sample s;
    nb_chain_row r;
    const int32_t m8_before = m8_tests(&chain), kf3_before = stations(&chain);
    int i;
    s.t = t;
    for (i = 0; i < 3; ++i) {
        s.acc[i] = in[i];
        s.mag[i] = in[3 + i];
        s.gyr[i] = in[6 + i];
    }
    s.md = in[9];
    s.flags = (uint32_t)in[10];
#ifdef FW_STAGES
    {
        uint32_t tk[FW_NSTAGE];
        step_stages(&chain, &s, &r, tk);
        for (i = 0; i < FW_NSTAGE; ++i) out[FW_NOUT_ROW + i] = (nb_real)tk[i];
    }
#else
    nb_chain_step(&chain, &s, &r);
#endif
    out[0] = r.inc;
    out[1] = r.azi;
    out[2] = r.gtf;
    out[3] = r.mtf;
    out[4] = r.md;
    for (i = 0; i < 4; ++i) out[5 + i] = r.sig[i];
    out[9] = r.inc1;
    out[10] = r.azi1;
    out[11] = r.gtf1;
    out[12] = r.rop;
    for (i = 0; i < 4; ++i) out[13 + i] = r.corr[i];
    out[17] = (nb_real)r.mag_corrected;
    out[18] = (nb_real)r.status;
    out[19] = (nb_real)r.flags;
    out[20] = (nb_real)((m8_tests(&chain) != m8_before ? 1 : 0) | (stations(&chain) != kf3_before ? 2 : 0));
}
