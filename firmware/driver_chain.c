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
 * Built with -DFW_STAGES (target only; nb_chain.c then built with -include fw_stages.h, whose
 * NB_STAGE_MARK reads SysTick at the hooks between nb_chain_step's stages) the driver gives
 * FW_NSTAGE more out columns: the ticks of each stage. The step is nb_chain_step itself (no
 * copy); its rows must equal the plain build's bit for bit (the script checks that).
 */
#include <stddef.h>
#include <stdint.h>

#include "driver.h"
#include "nb_chain.h"

/* ------------------------------------------------------------------ the configuration */
enum { K_R, K_D, K_I, K_B, K_OR };

/* one 16-bit word per field: the member's offset times 8, plus its kind (2 bytes, not 4) */
typedef uint16_t fw_cfg_field;
#define FW_CFG_OFF(f) ((unsigned)(f) >> 3)
#define FW_CFG_KIND(f) ((unsigned)(f) & 7u)

#define C(member, kind) (uint16_t)(offsetof(nb_chain_settings, member) * 8u + K_##kind)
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
    C(m2.gyro_step_weight, R),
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
    C(kf1.noise_of_assisted_reading, D),
    C(kf1.gyro_step_weight, D),
    C(kf1.mag_delay_s, D),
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
/* the offsets fit the word's 13 bits */
typedef char fw_cfg_fits[sizeof(nb_chain_settings) < 8192u ? 1 : -1];
#define FW_NOUT_ROW 21

#ifdef FW_STAGES
#include "fw_stages.h" /* FW_NSTAGE */
#else
#define FW_NSTAGE 0
#endif

const char fw_name[] = "chain";
const int fw_n_cfg = FW_NCFG;
const int fw_n_in = 11;
const int fw_n_out = FW_NOUT_ROW + FW_NSTAGE;
const unsigned fw_state_bytes = (unsigned)sizeof(nb_chain_state);

static nb_chain_state chain; /* the harness's one instance (a firmware has it statically) */

/* The configuration values are doubles; on the target every test and conversion of them is
 * made on their bits or after NB_RD (nb_real.h), so that no double arithmetic (soft-float on a
 * single-precision FPU) is linked. */
static uint64_t bits_of(double x) {
    union { double d; uint64_t u; } b;
    b.d = x;
    return b.u;
}

/* x == x */
static int not_nan(double x) { return (bits_of(x) << 1) <= (UINT64_C(0x7ff) << 53); }

/* (int32_t)x (toward zero) if |x| <= 2147483647, else 0 */
static int to_int32(double x, int32_t *out) {
    const uint64_t u = bits_of(x);
    const int e = (int)((u >> 52) & 0x7ffu) - 1023;
    uint32_t v;
    if (e < 0) { /* |x| < 1, also zero and subnormal (NaN and infinities have e = 1024) */
        *out = 0;
        return 1;
    }
    if (e > 30) return 0; /* |x| >= 2^31 */
    v = (uint32_t)(((u & ((UINT64_C(1) << 52) - 1u)) | (UINT64_C(1) << 52)) >> (52 - e));
    *out = (u >> 63) ? -(int32_t)v : (int32_t)v;
    return 1;
}

int fw_init(const double cfg[]) {
    nb_chain_settings s;
    char *z = (char *)&s;
    unsigned k;
    int i;
    /* every field comes from cfg (m3.offset_m: nb_chain_init takes accel_offset_m): no copy of
     * the defaults in the image */
    for (k = 0; k < sizeof s; ++k) z[k] = 0;
    for (i = 0; i < FW_NCFG; ++i) {
        char *p = (char *)&s + FW_CFG_OFF(settings[i]);
        const double x = cfg[i];
        switch (FW_CFG_KIND(settings[i])) {
        case K_R: *(nb_real *)p = NB_RD(x); break;
        case K_D: *(double *)p = x; break;
        case K_I:
            if (!to_int32(x, (int32_t *)p)) return 1;
            break;
        case K_B: *(int32_t *)p = (bits_of(x) << 1) != 0u; /* x != 0.0 */ break;
        default: /* K_OR: kf2.accel_sigma_ms2 */
            s.kf2.have_accel_sigma = not_nan(x);
            *(nb_real *)p = not_nan(x) ? NB_RD(x) : NB_R(0.0);
            break;
        }
    }
    if (!nb_m2_settings_valid(&s.m2) || !(NB_RD(s.total_ut) > NB_R(0.0)) || !(NB_RD(s.gravity) > NB_R(0.0)) ||
        !not_nan(s.dip_deg))
        return 1;
    nb_chain_init(&chain, &s);
    return 0;
}

/* ------------------------------------------------------------------ the per-stage counters */
#ifdef FW_STAGES
uint32_t fw_stage_ticks[FW_NSTAGE], fw_stage_prev;
#endif

/* ------------------------------------------------------------------ one row */
static int32_t m8_tests(const nb_chain_state *c) { return c->m8.n_fits + c->m8.n_rejected; }
static int32_t stations(const nb_chain_state *c) {
    return c->stations.ukf_depth.n_stations + c->stations.ukf_time.n_stations;
}

void fw_step(nb_stamp t, const nb_real in[], nb_real out[]) {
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
    for (i = 0; i < FW_NSTAGE; ++i) fw_stage_ticks[i] = 0u;
    fw_stage_prev = FW_SYST_CVR;
    nb_chain_step(&chain, &s, &r); /* nb_chain.c built with fw_stages.h: its marks fill the ticks */
    for (i = 0; i < FW_NSTAGE; ++i) out[FW_NOUT_ROW + i] = (nb_real)fw_stage_ticks[i];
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
