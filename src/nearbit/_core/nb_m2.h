/*
 * nb_m2: the compiled core of nearbit's M2 stage, fluxgate-assisted prediction and correction
 * of the accelerometers (nearbit.fusion.accel_assist.FluxgateAssistedAccel; seed eq. 2-4).
 * The Python class is the reference; this core follows it operation by operation and
 * tests/test_core_prefilter.py holds the two together (1e-9).
 *
 * A constant-gain filter of the accelerometer in a frame that follows the tool:
 *
 *     G^-(k+1) = carry(G(k)),      G(k+1) = G^-(k+1) + kappa (acc(k+1) - G^-(k+1))
 *
 * with the carry by form:
 *   NB_M2_GYRO:     G^- = Exp(-[w t_s x]) G, w the mean of the two gyro samples bounding
 *                   the step (Rodrigues; exact for any motion; the project's choice);
 *   NB_M2_ROTATION: the radial pair turned by the change of the fluxgate phase
 *                   atan2(By, Bx) (the seed's idea made physical); the axial channel is not
 *                   turned;
 *   NB_M2_PAPER:    eq. (2)-(4) as printed: each radial axis scaled by B(k+1)/B(k), the
 *                   measurement used where |B(k)| < paper_min_ut;
 *   NB_M2_OFF:      pass-through.
 * A sample without finite accelerometers (or, for the fluxgate forms, fluxgates) passes the
 * reading through and restarts the average; the gyro form restarts it too on a step without
 * two finite gyro samples or with dt <= 0.
 *
 * Units: accelerometer m/s^2, fluxgate uT, gyro rad/s, time s.
 *
 * How dt is derived (only the gyro form uses it; the caller's job for nb_m2_step, as in
 * nearbit.fusion.pipeline):
 *   - per-sample path (PaperPipeline.update): dt = t - t_prev, 0 on the first sample (so the
 *     gyro form restarts there); the step is always called (gyr given) and st->t_last is set
 *     to t after every sample so a later batch continues;
 *   - batch path (nb_m2_batch, FluxgateAssistedAccel.batch): with a gyro, dt[i] = time[i] -
 *     t_prev, t_prev starting at st->t_last, and dt = 0 where t_prev is not finite;
 *     st->t_last ends at the last time (unchanged without a gyro).
 *
 * Plain C99 in nb_real (nb_real.h), no heap, no static mutable data; the state is the
 * caller's and can be copied with memcpy.
 */
#ifndef NB_M2_H
#define NB_M2_H

#include "nb_real.h"

#ifdef __cplusplus
extern "C" {
#endif

/* AccelAssistSettings.form */
#define NB_M2_GYRO 0     /* 'gyro' */
#define NB_M2_ROTATION 1 /* 'rotation' */
#define NB_M2_PAPER 2    /* 'paper' */
#define NB_M2_OFF 3      /* 'off' */

/* AccelAssistSettings, same fields and defaults (form: one of NB_M2_*). */
typedef struct {
    int32_t form;         /* NB_M2_GYRO / _ROTATION / _PAPER / _OFF */
    nb_real gain;         /* kappa, 0 < kappa <= 1 (1 passes the measurement through) */
    nb_real paper_min_ut; /* below this |B(k)| the paper form's ratio is not used, uT */
    nb_real gyro_step_weight; /* gyro form: a step turns by w (this sample) + (1 - w) (the previous) */
} nb_m2_settings;

#define NB_M2_SETTINGS_DEFAULT {NB_M2_ROTATION, NB_R(0.2), NB_R(2.0), NB_R(0.5)}

typedef struct {
    nb_m2_settings s;
    nb_real g[3];      /* the estimate, m/s^2 (NaN: none; restart on the next sample) */
    nb_real b_prev[3]; /* the previous sample's fluxgates, uT */
    nb_real w_prev[3]; /* the previous sample's gyro, rad/s (gyro form) */
    nb_time t_last;    /* time of the last sample of the previous batch (NaN: none) */
} nb_m2_state;

/* 1 when the settings are valid (a known form, 0 < gain <= 1), as the Python constructor
 * checks; the core itself does not refuse invalid settings. */
int nb_m2_settings_valid(const nb_m2_settings *s);

/* Start a filter (settings NULL: the defaults). */
void nb_m2_init(nb_m2_state *st, const nb_m2_settings *settings);

/* Forget the estimate (the next usable sample restarts it). */
void nb_m2_reset(nb_m2_state *st);

/* One sample (FluxgateAssistedAccel.update): acc m/s^2, mag uT, gyr rad/s (NULL: none, as
 * Python's None), dt s since the previous sample (gyro form). out may be acc itself. */
void nb_m2_step(nb_m2_state *st, const nb_real acc[3], const nb_real mag[3], const nb_real gyr[3], nb_real dt,
                nb_real out[3]);

/* FluxgateAssistedAccel.batch over n rows (acc, mag, gyr, out: n x 3 row-major). gyr NULL:
 * no gyro (then time is not used). Returns 0, or -1 without touching anything when the gyro
 * form lacks gyr or time, or when gyr is given without time. */
int nb_m2_batch(nb_m2_state *st, long n, const nb_real *acc, const nb_real *mag, const nb_real *gyr,
                const nb_stamp *time, nb_real *out);

#ifdef __cplusplus
}
#endif

#endif /* NB_M2_H */
