/*
 * nb_kf2: the compiled core of nearbit's KF2 / M5 stage, along-hole motion and measured depth
 * (nearbit.fusion.kf2.DepthFilter; seed section 2.2, eq. 13-17). The Python class is the
 * reference; this core follows it operation by operation and tests/test_core_prefilter.py
 * holds the two together (1e-9).
 *
 * State x = (h, v, a): measured depth (m), rate of penetration (m/s), along-hole acceleration
 * (m/s^2), with the constant-acceleration model (eq. 16 as intended, docs/seed-deviations.md)
 *
 *     F = [[1, t_s, t_s^2/2], [0, 1, t_s], [0, 0, 1]],
 *
 * white-jerk process noise plus a random walk of the rate, a Gauss-Markov acceleration
 * (relaxes to 0 with accel_decay_s), and a Joseph-form scalar update of the acceleration by
 * the along-hole accelerometer a_axial = g cos I - acc_z (eq. 13 in the project's signs).
 * Without any known depth the rate is clipped to [0, max_rop] and the depth only advances, by
 * at most max_rop * dt. Once a depth is known (an md channel, or the surface tally at the
 * connections) the filter becomes depth tracking: a known depth is the depth; between known
 * depths it advances at the least-squares rate of the known depths against drilling time
 * (time not at rest), learnt over at least rop_window_s; at rest (a survey stop) it is frozen
 * and reports rate 0.
 *
 * Units: depth m, rate m/s (settings in m/h as the Python ones), acceleration m/s^2, time s.
 *
 * How dt is derived (the caller's job for nb_kf2_step, as in nearbit.fusion.pipeline):
 *   - per-sample path (PaperPipeline._finish with step=True): dt = t - t_prev, 0 on the first
 *     sample; accel_var is KF1's axial vibration variance, 1.0 where it is NaN; st->t_last is
 *     set to t after every sample so a later batch continues;
 *   - batch path (nb_kf2_batch, DepthFilter.batch): dt[k] = time[k] - time[k-1], the first
 *     row's from st->t_last when finite, else 0; st->t_last ends at time[n-1].
 * dt is an nb_time (a difference of two nb_time times, nb_real.h): the drilling-time clocks
 * add it up as nb_time (double in the double build, exact int64 ticks in the single build);
 * the filter arithmetic uses it as nb_real (nb_tsec).
 *
 * Plain C99 in nb_real (nb_real.h), no heap, no static mutable data; the state is the
 * caller's and can be copied with memcpy. The drilling-time clocks are nb_time (double, or
 * int64 ticks in the single build: they accumulate sample steps over hours, which a float
 * could not). The batch path takes its times as nb_stamp (double seconds in both builds).
 */
#ifndef NB_KF2_H
#define NB_KF2_H

#include "nb_real.h"

#ifdef __cplusplus
extern "C" {
#endif

/* DepthFilterSettings, same fields and defaults; accel_sigma_ms2 = None is
 * have_accel_sigma = 0 (then the per-sample accel_var is the measurement variance). */
typedef struct {
    nb_real accel_sigma_ms2;              /* 1 sigma of the along-hole acceleration (if have_accel_sigma) */
    nb_real jerk_sigma;                   /* process noise on the acceleration, m/s^3 */
    nb_real max_rop_m_per_h;              /* upper bound of the rate */
    nb_real rop_walk_m_per_h_per_sqrt_s;  /* how fast the rate may change */
    nb_real start_md_m;                   /* depth before anything is known */
    nb_real accel_decay_s;                /* Gauss-Markov time constant of the acceleration */
    nb_real rop_window_s;                 /* drilling time the rate is learnt over */
    int32_t have_accel_sigma;             /* 0: accel_sigma_ms2 is None */
} nb_kf2_settings;

#define NB_KF2_SETTINGS_DEFAULT \
    {NB_R(0.0), NB_R(1e-6), NB_R(400.0), NB_R(2.0), NB_R(0.0), NB_R(10.0), NB_R(10.0), 0}

typedef struct {
    nb_kf2_settings s;
    nb_real x[3];       /* depth m, rate m/s, acceleration m/s^2 */
    nb_real P[3][3];    /* covariance */
    nb_real anchor_md;  /* last known depth used to learn the rate (NaN) */
    nb_real last_md;    /* the last known depth (NaN) */
    nb_real fit[5];     /* n, sum t, sum d, sum t^2, sum t d of known depths since the anchor */
    nb_time drill_time; /* drilling time since the anchor, s */
    nb_time since_known; /* drilling time since the last known depth, s */
    nb_time t_last;     /* time of the last sample of the previous batch (NaN: none) */
    int32_t have_depth; /* a depth has been known: depth tracking */
} nb_kf2_state;

/* Start a filter (settings NULL: the defaults). */
void nb_kf2_init(nb_kf2_state *st, const nb_kf2_settings *settings);

/* One sample (DepthFilter.update): dt s (nb_time: the drilling-time clocks add it up as
 * nb_time, so the rate windows close on the same rows as the reference's), a_axial m/s^2 (NaN: none), accel_var (m/s^2)^2 (used
 * without accel_sigma), md_known m (NaN: none), at_rest (a survey stop). Writes the depth
 * (m) and the rate of penetration (m/s; 0 at rest). */
void nb_kf2_step(nb_kf2_state *st, nb_time dt, nb_real a_axial, nb_real accel_var, nb_real md_known, int at_rest,
                 nb_real *md, nb_real *rop);

/* DepthFilter.batch over n rows. accel_var: per row, or NULL to use accel_var_all on every
 * row; md_known NULL: none; at_rest NULL: never (else nonzero bytes). Outputs md, rop (n). */
void nb_kf2_batch(nb_kf2_state *st, long n, const nb_stamp *time, const nb_real *a_axial, const nb_real *accel_var,
                  nb_real accel_var_all, const nb_real *md_known, const unsigned char *at_rest, nb_real *md,
                  nb_real *rop);

#ifdef __cplusplus
}
#endif

#endif /* NB_KF2_H */
