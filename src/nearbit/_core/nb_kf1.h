/*
 * nb_kf1: the compiled core of nearbit's KF1 attitude filter (nearbit.fusion.kf1.AttitudeEKF).
 *
 * A multiplicative quaternion EKF with 8 error states (attitude 3, gyro bias 3, axial fluxgate
 * bias 1, reference dip 1): alignment by de-rotated averaging and TRIAD, exact exponential
 * propagation, Joseph updates (fluxgates, then accelerometers), on-the-fly vibration estimate
 * with shock gating, magnetic disturbance rejection (total field, dip and innovation tests;
 * heading re-acquisition), reopen, mag_trusted and gaps.
 * The Python class is the reference; this core follows it operation by operation and the
 * cross-check tests (tests/test_core_kf1.py) hold the two together.
 *
 * Plain C99 in nb_real (nb_real.h: double by default, float with -DNB_SINGLE for an FPU with
 * single precision only, e.g. a Cortex-M4F); absolute times are nb_time (nb_real.h: double
 * in the double build, int64 ticks in the single) and only their differences become nb_real.
 * No heap, no static mutable data: every quantity lives in the caller's nb_kf1_state, so any
 * number of filters can run side by side and the state can be copied, saved and restored
 * with memcpy. Only <math.h> is needed (sqrt,
 * sin, cos, atan2, asin, hypot, copysign, fabs; their float forms in the single build).
 * The double build follows the Python reference to rounding; the single build is the same
 * code in float, with these precision measures (each only under NB_SINGLE, so the double
 * build stays bit for bit the reference's): the alignment sums (nb_asum: double in the double
 * build, as the reference's) are in float about the window's first de-rotated reading in the
 * single build (thousands of ~g^2 whose spread is the vibration variance: about a pivot the
 * spread is summed directly, with no cancellation of two ~g^2, and no double arithmetic,
 * which is soft-float on a single-precision FPU), 1 - cos(a) is
 * 2 sin^2(a/2) in the exact rotation of the covariance, and the propagated covariance is
 * symmetrised (the Joseph update already is).
 *
 * Units: gyro rad/s, accelerometer m/s^2, fluxgate uT, time s (see docs/conventions.md: tool
 * frame z downhole, NED navigation frame, Hamilton quaternion scalar first, tool to NED).
 */
#ifndef NB_KF1_H
#define NB_KF1_H

#include <stdint.h>

#include "nb_real.h"

#ifdef __cplusplus
extern "C" {
#endif

#define NB_KF1_NX 8 /* error states: attitude 3, gyro bias 3, axial fluxgate bias 1, dip 1 */

/* Status of a sample, the same as the Python class's strings. */
#define NB_KF1_WARM_UP 0   /* 'warm_up': aligning, no estimate yet */
#define NB_KF1_OK 1        /* 'ok': propagated and updated by at least one sensor triad */
#define NB_KF1_PREDICTED 2 /* 'predicted': propagated only (no usable reading, or a shock) */
#define NB_KF1_MAG_DISTURBED 3 /* 'mag_disturbed': the fluxgate reading was not the reference field */
#define NB_KF1_NO_HEADING 4    /* 'no_heading': aligned on gravity alone, the heading not yet known */

/* Sensor specification and tuning: the fields and defaults of AttitudeFilterSettings. The
 * settings are a configuration record in double in both builds (the Python dataclass's values
 * exactly, the same bytes on host and firmware); nb_kf1_init converts them once into the
 * filter's nb_real copy (nb_kf1_tuning, below). */
/* the alignment sums: double in the double build (the reference's), float in the single build
 * (about a pivot, see above) */
#ifdef NB_SINGLE
typedef float nb_asum;
#else
typedef double nb_asum;
#endif

typedef struct {
    double gyro_noise_dps;                /* white noise sigma of one gyro sample */
    double gyro_bias_dps;                 /* 1 sigma of the initial gyro bias */
    double gyro_bias_walk_dps_per_sqrt_s; /* gyro bias random walk */
    double accel_noise_ms2;               /* accelerometer noise floor */
    double mag_noise_ut;                  /* fluxgate noise + what the interference correction leaves */
    double vibration_tc_s;                /* time constant of the vibration estimate */
    double align_s;                       /* alignment window */
    double align_wait_s;                  /* how long the alignment waits for trusted fluxgates */
    double gate_sigma;                    /* accelerometer innovations beyond this are shocks */
    double reopen_deg;                    /* 1 sigma the attitude is reopened to */
    double axial_mag_bias_ut;             /* prior 1 sigma of the axial fluxgate bias (0: off) */
    double rephase_deg;                   /* 1 sigma about the axis after a re-phase (gap) */
    double align_target_deg;              /* align past align_s until pinned to this */
    double align_max_s;                   /* ... but no longer than this */
    double mag_total_tol_ut;              /* total-field tolerance against the reference */
    double mag_dip_tol_deg;               /* dip tolerance against the reference */
    double mag_gate_sigma;                /* fluxgate innovation gate (Mahalanobis) */
    double mag_test_tc_s;                 /* time constant of the low-passed field tests */
    double mag_return_s;                  /* field must pass this long before it is used again */
    double mag_reacquire_s;               /* QC passes but innovation fails this long: re-acquire */
    double axial_refit_s;                 /* an axial-bias step explains a QC failure this long */
    double axial_bias_min_obs;            /* axial bias corrected only above this observability */
    double mag_dip_sigma_deg;             /* 1 sigma of the reference dip (state 8) */
    double mag_sharpens_inclination;      /* 0: the fluxgates never move inclination */
    double noise_of_assisted_reading;     /* 1: the accelerometer noise is learnt from the reading given */
    double gyro_step_weight;              /* a step turns by w (this sample) + (1 - w) (the previous) */
    double mag_delay_s;                   /* the fluxgates lag the gyros by this (s): readings turned forward */
} nb_kf1_settings;

/* The settings' fields, in order, once for every binding that reads them by name:
 * NB_KF1_SETTINGS_FIELDS(X) expands X(name) for each field of nb_kf1_settings. */
#define NB_KF1_SETTINGS_FIELDS(X) \
    X(gyro_noise_dps) X(gyro_bias_dps) X(gyro_bias_walk_dps_per_sqrt_s) X(accel_noise_ms2) \
    X(mag_noise_ut) X(vibration_tc_s) X(align_s) X(align_wait_s) X(gate_sigma) X(reopen_deg) \
    X(axial_mag_bias_ut) X(rephase_deg) X(align_target_deg) X(align_max_s) X(mag_total_tol_ut) \
    X(mag_dip_tol_deg) X(mag_gate_sigma) X(mag_test_tc_s) X(mag_return_s) X(mag_reacquire_s) \
    X(axial_refit_s) X(axial_bias_min_obs) X(mag_dip_sigma_deg) X(mag_sharpens_inclination) \
    X(noise_of_assisted_reading) X(gyro_step_weight) X(mag_delay_s)

#define NB_KF1_SETTINGS_DEFAULT \
    {0.05, 0.2, 1e-4, 0.01, 0.3, 1.0, 2.0, 20.0, 4.0, 10.0, 0.0, 5.0, 9.0, 10.0, 0.3, 0.45, 4.0, 0.5, 1.0, 30.0, 5.0, \
     0.34, 0.15, 1.0, 0.0, 0.5, 0.0}

/* The settings as the filter uses them: the same fields in nb_real, in the same order (nb_kf1_set_settings
 * converts them in one loop over that order). */
typedef struct {
    nb_real gyro_noise_dps, gyro_bias_dps, gyro_bias_walk_dps_per_sqrt_s, accel_noise_ms2, mag_noise_ut,
        vibration_tc_s, align_s, align_wait_s, gate_sigma, reopen_deg, axial_mag_bias_ut, rephase_deg,
        align_target_deg, align_max_s, mag_total_tol_ut, mag_dip_tol_deg, mag_gate_sigma, mag_test_tc_s,
        mag_return_s, mag_reacquire_s, axial_refit_s, axial_bias_min_obs, mag_dip_sigma_deg,
        mag_sharpens_inclination, noise_of_assisted_reading, gyro_step_weight, mag_delay_s;
} nb_kf1_tuning;

/* The filter's whole state. Members mirror the Python attributes of the same names; treat
 * them as private and use the readers below (they are public so the state can be set, e.g.
 * by the Python binding, and saved/restored as a block). */
typedef struct {
    nb_kf1_tuning s;          /* the settings, in nb_real */
    nb_real m_n[3];            /* reference field, NED, uT */
    nb_real g;                 /* gravity, m/s^2 */
    nb_real q[4];              /* attitude, tool to NED */
    nb_real bias[3];           /* gyro bias, rad/s */
    nb_real mag_bias_z;        /* axial fluxgate bias, uT */
    nb_real dip_error;         /* error of the reference dip, rad */
    nb_real P[NB_KF1_NX][NB_KF1_NX]; /* error covariance */
    int32_t aligned;          /* an estimate exists */
    int32_t status;           /* NB_KF1_WARM_UP / _OK / _PREDICTED / _MAG_DISTURBED / _NO_HEADING */
    int32_t heading_known;    /* 0 after an alignment on gravity alone, until the fluxgates give it */
    int64_t n_gated;          /* accelerometer updates skipped as shocks */
    int64_t n_mag_rejected;   /* fluxgate readings rejected as disturbed */
    int64_t n_reacquired;     /* heading re-acquisitions */
    /* magnetic disturbance detector */
    nb_real mag_avg[3];        /* low-passed fluxgate reading in the tool frame, uT (NaN: none) */
    nb_real mag_avg_bz;        /* the axial bias mag_avg is corrected by, uT */
    nb_time t_axial_since;     /* since when a step of the axial bias explains the field (NaN) */
    nb_time t_mag_bad;         /* last time a fluxgate test failed (NaN: never) */
    nb_time t_qc_bad;          /* last time the total-field or dip test failed */
    nb_time t_inno_good;       /* last time the innovation test passed */
    nb_time t_heading_since;   /* heading unknown: since when the field passes QC (NaN) */
    /* alignment accumulators */
    nb_real q_rel[4];          /* current tool frame -> first sample's frame */
    nb_asum sum_b[3];         /* alignment sums (nb_asum, see above): the finite fluxgate */
    int64_t n_align;          /* readings, de-rotated, and their count */
    nb_asum sum_ga[3];        /* the accelerometer reading, de-rotated, and its squares */
    nb_asum sum_gga;
    int64_t n_ga;             /* rows with a usable accelerometer */
#ifdef NB_SINGLE
    nb_real piv_b[3];         /* the single build's sums are about these: the window's first */
    nb_real piv_a[3];         /* de-rotated fluxgate and accelerometer readings */
#endif
    nb_time t0;                /* start of the alignment window (NaN: none yet) */
    nb_time t_first;           /* first sample's time */
    nb_time t_prev;            /* previous sample's time (NaN: none yet) */
    nb_real w_prev[3];         /* previous finite gyro reading (NaN: none yet) */
    nb_real vib[3];            /* vibration variance per axis, (m/s^2)^2 (NaN before alignment) */
    nb_real dt;                /* last step used by the vibration estimate */
} nb_kf1_state;

/* Start a filter: settings (NULL: the defaults), reference field NED (uT), gravity (m/s^2). */
void nb_kf1_init(nb_kf1_state *st, const nb_kf1_settings *settings, const nb_real field_ned_ut[3],
                 nb_real gravity);

/* Replace the settings of a running filter (the binding does this on every call, as the
 * Python object's settings may have been changed); NULL: the defaults. */
void nb_kf1_set_settings(nb_kf1_state *st, const nb_kf1_settings *settings);

/* One sample at time t (s). acc_raw: accelerometer before any pre-filter, for the vibration
 * estimate (NULL: use acc). gap: samples were lost before this one. mag_trusted: 0 while the
 * fluxgates await their interference correction. NaN readings are skipped (NaN gyro:
 * the previous rate, and the attitude is opened). Returns 1 when an estimate exists. */
int nb_kf1_update(nb_kf1_state *st, nb_time t, const nb_real gyr[3], const nb_real acc[3],
                  const nb_real mag[3], const nb_real acc_raw[3], int gap, int mag_trusted);

/* The fluxgate model changed under the filter: reopen the attitude and gyro bias covariance
 * (no effect before the alignment). */
void nb_kf1_reopen(nb_kf1_state *st);

/* Readers. */
int nb_kf1_aligned(const nb_kf1_state *st);
int nb_kf1_status(const nb_kf1_state *st);
void nb_kf1_get_q(const nb_kf1_state *st, nb_real q[4]);
void nb_kf1_get_P(const nb_kf1_state *st, nb_real P[NB_KF1_NX * NB_KF1_NX]); /* row-major */
void nb_kf1_get_vib(const nb_kf1_state *st, nb_real vib[3]);
/* The attitude error's covariance, row-major 3 x 3 (AttitudeEKF.attitude_covariance). */
void nb_kf1_attitude_covariance(const nb_kf1_state *st, nb_real p3[9]);
/* gyr less the gyro bias estimated so far (rad/s): the rate M2 carries its estimate by */
void nb_kf1_unbiased_rate(const nb_kf1_state *st, const nb_real gyr[3], nb_real out[3]);

#ifdef __cplusplus
}
#endif

#endif /* NB_KF1_H */
