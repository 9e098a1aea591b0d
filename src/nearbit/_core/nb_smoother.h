/*
 * nb_smoother: the per-row work of nearbit's offline method (--method nearbit-offline,
 * nearbit.fusion.smoother: a forward and a backward KF1 pass fused per row as a two-filter
 * smoother), in plain C99.
 *
 * Two parts, each the port of the Python named in its comment (the Python is the reference;
 * this core follows it operation by operation and tests/test_core_smoother.py holds the two
 * together):
 *
 *  - a filter pass (the loops of passes 2 and 3 of smoother._offline_passes): per row M2
 *    (nb_m2, seed eq. 2-4) on the rotation-compensated accelerometers, then KF1 (nb_kf1) with
 *    the reopen of a changed interference correction; the dt M2 derives is its batch's
 *    (dt = t - t_prev, 0 on the first row). The backward pass is the same step over the
 *    time-reversed rows with negated time and gyro (the caller's job, see the binding);
 *
 *  - the fused row (smoother._offline_rows with smoother.fuse_two_filters): the forward and
 *    backward attitude estimates as independent measurements,
 *
 *        delta = Log(q_f^-1 (x) q_b),   delta_s = P_f (P_f + P_b)^-1 delta,
 *        q_s = q_f (x) Exp(delta_s),    P_s = P_f - P_f (P_f + P_b)^-1 P_f  (symmetrised),
 *
 *    (a row where one side is missing takes the other), then the angles and MTF of q_s
 *    (nb_attitude_angles), their 1 sigma (nb_angle_sigmas with the accelerometer bias as tilt
 *    floor), the near-vertical and along-field tests (M7's, nb_angles) and the row's status as
 *    a bit mask (NB_SM_ST_*, in the order _offline_rows joins its reasons).
 *
 * Units: angles rad inside, the row's outputs in degrees (np.degrees: x * (180 / pi));
 * covariances rad^2 (body-frame attitude error, q_true = q (x) Exp(dtheta)); field uT,
 * gravity and accelerometers m/s^2, gyro rad/s, time s (nb_stamp, double in both builds).
 *
 * No heap, no static mutable data; every state is the caller's (copy it with memcpy). Only
 * <math.h>; computes in nb_real (double, or float with -DNB_SINGLE, see nb_real.h).
 */
#ifndef NB_SMOOTHER_H
#define NB_SMOOTHER_H

#include <stdint.h>

#include "nb_angles.h"
#include "nb_kf1.h"
#include "nb_m2.h"
#include "nb_real.h"

#ifdef __cplusplus
extern "C" {
#endif

/* the row's status bits, in the order _offline_rows joins its reasons with '+' (no bit: 'ok');
 * the first four are the reader's row flags (nearbit.streams.stream.FLAG_*) */
#define NB_SM_ST_NAN_READING 1u     /* 'nan_reading' */
#define NB_SM_ST_SATURATED 2u       /* 'saturated' */
#define NB_SM_ST_TIME_GAP 4u        /* 'time_gap' */
#define NB_SM_ST_OUTLIER 8u         /* 'outlier' */
#define NB_SM_ST_NO_ESTIMATE 16u    /* 'no_estimate': neither pass has an attitude */
#define NB_SM_ST_MAG_DISTURBED 32u  /* 'mag_disturbed': a pass rejected the fluxgate reading */
#define NB_SM_ST_NO_HEADING 64u     /* 'no_heading': neither pass has a heading */
#define NB_SM_ST_NEAR_VERTICAL 128u /* 'near_vertical': no azimuth, no GTF */
#define NB_SM_ST_ALONG_FIELD 256u   /* 'along_field': no MTF */
#define NB_SM_ST_MAG_DEAD_AXIS 512u /* 'mag_dead_axis' */
#define NB_SM_NSTATUS 10

/* the status bits' names, in order of the bits (bit i: name i) */
const char *nb_smoother_status_name(int bit);

/* ------------------------------------------------------------------ a filter pass */

/* M2 then KF1 over the rows of one direction. */
typedef struct {
    nb_m2_state m2;
    nb_kf1_state kf1;
} nb_smoother_pass;

/* Start a pass: M2's settings (NULL: the defaults), KF1's (NULL: the defaults), the
 * reference field NED (uT) and gravity (m/s^2). */
void nb_smoother_pass_init(nb_smoother_pass *st, const nb_m2_settings *m2, const nb_kf1_settings *kf1,
                           const nb_real field_ned_ut[3], nb_real gravity);

/* One row as the pass sees it (the backward pass: time and gyro negated): M2 on acc_c with
 * mag_c (NaN rows of a dead axis included), then KF1 (reopened first when reopen; acc_c is
 * KF1's raw accelerometer for the vibration estimate; the fluxgates are trusted, as the
 * offline passes give KF1 no mag_trusted). Returns 1 when an estimate exists; q (4) and
 * P (3x3 row-major, the attitude block of KF1's covariance) are then set, else NaN. The
 * row's KF1 status: nb_kf1_status(&st->kf1). */
int nb_smoother_pass_step(nb_smoother_pass *st, nb_stamp t, const nb_real acc_c[3], const nb_real mag_c[3],
                          const nb_real gyr[3], int gap, int reopen, nb_real q[4], nb_real P[9]);

/* ------------------------------------------------------------------ the fused row */

/* fuse_two_filters for one row: q (4) and P (3x3 row-major) of the two-filter smoother from
 * the forward (q_f, P_f) and backward (q_b, P_b) estimates; a side is missing when any of its
 * numbers is not finite. Returns 0 (neither: q, P NaN), 1 (forward only), 2 (backward only)
 * or 3 (both, fused). */
int nb_smoother_fuse(const nb_real q_f[4], const nb_real P_f[9], const nb_real q_b[4], const nb_real P_b[9],
                     nb_real q[4], nb_real P[9]);

/* The settings of the row: the reference field, the accelerometer bias and the toolface's. */
typedef struct {
    double field_ned_ut[3];        /* ReferenceField.ned_ut(), uT */
    double gravity;                /* m/s^2 */
    double accel_bias_ms2;         /* PaperSettings.accel_bias_ms2: the tilt floor is its ratio to gravity */
    double mag_misalignment_deg;   /* PaperSettings.mag_misalignment_deg: the heading floor */
    double dip_deg;                /* reference dip, deg, down positive */
    double declination_deg;        /* deg, east positive */
    nb_toolface_settings toolface; /* PaperSettings.toolface (vertical_inc_deg, along_field_deg) */
} nb_smoother_settings;

#define NB_SMOOTHER_SETTINGS_DEFAULT {{NAN, NAN, NAN}, 9.80665, 0.003, 0.1, NAN, 0.0, NB_TOOLFACE_SETTINGS_DEFAULT}

/* What the row needs, derived once from the settings (constant per run). */
typedef struct {
    nb_real m_n[3];         /* reference field, NED, uT */
    nb_real tilt_floor;     /* accel_bias_ms2 / gravity, rad */
    nb_real heading_floor;  /* mag_misalignment_deg, rad */
    nb_real declination;    /* radians(declination_deg) */
    nb_toolface_state tf;   /* dip, vertical_inc, cos_along */
} nb_smoother_state;

void nb_smoother_init(nb_smoother_state *st, const nb_smoother_settings *settings);

/* One row of _offline_rows: the two passes' estimates (q NaN: none) and KF1 statuses
 * (NB_KF1_*), the row's reader flags (NB_SM_ST_ bits 1-8 of it are used) and whether a radial
 * fluxgate axis is dead there. out (8): inc, azi, gtf, mtf (deg, NaN where _offline_rows
 * reports none) and their 1 sigma (deg). q_out / P_out (may be NULL): the fused estimate.
 * Returns the NB_SM_ST_* bits. */
uint32_t nb_smoother_row(const nb_smoother_state *st, const nb_real q_f[4], const nb_real P_f[9], int status_f,
                         const nb_real q_b[4], const nb_real P_b[9], int status_b, uint32_t flags, int dead,
                         nb_real out[8], nb_real q_out[4], nb_real P_out[9]);

#ifdef __cplusplus
}
#endif

#endif /* NB_SMOOTHER_H */
