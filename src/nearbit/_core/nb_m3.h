/*
 * nb_m3: the compiled core of nearbit's M3 stage, rotation-speed compensation of the radial
 * accelerometers (nearbit.fusion.rotation.RotationCompensator; seed section 2, "rotation
 * speed compensation"). The Python class is the reference; this core follows it operation by
 * operation and tests/test_core_prefilter.py holds the two together (1e-9).
 *
 * An accelerometer at radial offset r = (rx, ry, 0) from the tool axis of a string turning at
 * w_z reads, besides gravity,
 *
 *     -(dw/dt x r + w x (w x r)) = w_z^2 (rx, ry, 0) - dw_z/dt (-ry, rx, 0)
 *
 * (centripetal term outward, tangential term against the spin-up). The stage adds the
 * opposite back: w_z is the z gyro of the sample, dw_z/dt comes from a critically damped
 * alpha-beta tracker of the gyro (poles at exp(-dt/tc): alpha = 1 - p^2, beta = (1 - p)^2/dt).
 * The seed prints no equation for this step; this is the physics it names.
 *
 * Units: accelerometer m/s^2, gyro rad/s, offset m, time s.
 *
 * How dt is derived (the caller's job for nb_m3_step, as in nearbit.fusion.pipeline):
 *   - per-sample path (PaperPipeline.update): dt = t - t_prev, or 1e-3 when that is not > 0
 *     (the first sample, a repeated or backward time); the step is only called while
 *     nb_m3_active() (offset not zero; otherwise the accelerometer passes through), and
 *     st->t_last is set to t after every sample (active or not) so a later batch continues;
 *   - batch path (nb_m3_batch, RotationCompensator.batch): dt[k] = time[k] - time[k-1]; the
 *     first row's dt continues from st->t_last when finite, else time[0] - prev with
 *     prev = time[0] - (time[1] - time[0]) (n > 1) or time[0] - 1.0 (n == 1). An inactive
 *     compensator copies the accelerometers and leaves the state (t_last included) untouched.
 * The dt of the very first sample is not used (the tracker starts on it).
 *
 * Plain C99 in nb_real (nb_real.h), no heap, no static mutable data; the state is the
 * caller's and can be copied with memcpy.
 */
#ifndef NB_M3_H
#define NB_M3_H

#include "nb_real.h"

#ifdef __cplusplus
extern "C" {
#endif

/* RotationCompensationSettings, same fields and defaults. */
typedef struct {
    nb_real offset_m[2];       /* (rx, ry) of the accelerometers from the axis, m */
    nb_real rate_tracker_tc_s; /* time constant of the dw_z/dt tracker, s */
} nb_m3_settings;

#define NB_M3_SETTINGS_DEFAULT {{NB_R(0.0), NB_R(0.0)}, NB_R(0.05)}

typedef struct {
    nb_m3_settings s;
    nb_real omega;     /* tracked w_z, rad/s (NaN: the tracker has not started) */
    nb_real omega_dot; /* tracked dw_z/dt, rad/s^2 */
    nb_time t_last;    /* time of the last sample of the previous batch (NaN: none) */
} nb_m3_state;

/* Start a compensator (settings NULL: the defaults). */
void nb_m3_init(nb_m3_state *st, const nb_m3_settings *settings);

/* 1 when the offset is not zero (otherwise the stage is a pass-through). */
int nb_m3_active(const nb_m3_state *st);

/* One sample (RotationCompensator.update): acc m/s^2, gyr rad/s, dt s. A non-finite gyro z
 * passes acc through and leaves the tracker. out may be acc itself. */
void nb_m3_step(nb_m3_state *st, const nb_real acc[3], const nb_real gyr[3], nb_real dt, nb_real out[3]);

/* RotationCompensator.batch over n rows (acc, gyr, out: n x 3 row-major; out may be acc). */
void nb_m3_batch(nb_m3_state *st, long n, const nb_stamp *time, const nb_real *acc, const nb_real *gyr,
                 nb_real *out);

#ifdef __cplusplus
}
#endif

#endif /* NB_M3_H */
