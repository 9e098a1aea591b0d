/*
 * nb_chain: nearbit's whole real-time chain in one caller-owned struct
 * (nearbit.fusion.pipeline.PaperPipeline, the seed's method M8 -> M3 -> M2 -> KF1 -> KF2 ->
 * KF3 -> M7, with the per-row input screen of nearbit.api).
 *
 * Per sample (nb_chain_step), in the order of PaperPipeline.batch:
 *   - the screen of nearbit.api (_flag_nonfinite, flag_gross_errors): a NaN/inf reading flags
 *     the row 'nan_reading'; a finite triad no downhole motion explains (|acc| > 60 g or all
 *     zero, |mag| > 4 F or all zero, any |w| > 60 rad/s) is set to NaN and the row flagged
 *     'outlier'. A row that already carries the outlier flag has been screened (the reader
 *     never sets it) and is left as it is, so screening twice is screening once;
 *   - _usable: a row flagged NaN or saturated gives no accelerometer or fluxgate reading;
 *   - M8 (nb_m8, seed eq. 27-33) on the fluxgates; a dead radial axis: no fluxgates for M2/KF1;
 *   - M3 (nb_m3) rotation compensation, M2 (nb_m2, eq. 2-4) fluxgate/gyro-assisted accelerometers;
 *   - PaperPipeline._mag_state: may KF1 trust the fluxgates, did the correction jump (reopen);
 *   - KF1 (nb_kf1) attitude EKF; its angles and their 1 sigma (nb_angles, angle_sigmas with the
 *     accelerometer bias as tilt floor);
 *   - KF2 (nb_kf2, eq. 13-17) on a = g cos I - acc_z with the rest test (rest_rpm,
 *     rest_vibration_g); md reported once a depth has been seen;
 *   - KF3 (nb_kf3's station driver, eq. 18-24) when use_kf3, rows without heading aside;
 *   - M7 (nb_angles' dynamic toolface, eq. 25-26), the near-vertical / along-field / trajectory
 *     lag tests and the row's status as a bit mask (NB_CHAIN_ST_*).
 * The times each stage's batch derives (dt = t - t_prev, 0 on the first row) are the chain's:
 * nb_chain_step over the rows of a stream equals PaperPipeline.batch over it, and any split
 * of the rows into steps gives the same rows (the chain follows the batch path; where the
 * Python per-sample PaperPipeline.update derives dt differently, i.e. for repeated or backward
 * times, it follows batch).
 *
 * The Python pipeline is the reference; this core calls the stages' cores, which follow their
 * Python classes operation by operation, and tests/test_core_chain.py holds the chain to the
 * Python pipeline (1e-9 in degrees or relative, identical statuses) in the double build.
 *
 * Plain C99 in nb_real (double, or float with -DNB_SINGLE; time stamps nb_stamp = double,
 * inside nb_time: nb_real.h), no heap, no static mutable data: the whole chain is the caller's nb_chain_state (copy it with memcpy).
 * Units: accelerometer m/s^2, fluxgate uT, gyro rad/s, time s, depth m; the row's angles and
 * sigmas in degrees, the rate of penetration in m/h.
 */
#ifndef NB_CHAIN_H
#define NB_CHAIN_H

#include <stdint.h>

#include "nb_angles.h"
#include "nb_kf1.h"
#include "nb_kf2.h"
#include "nb_kf3.h"
#include "nb_m2.h"
#include "nb_m3.h"
#include "nb_m8.h"
#include "nb_real.h"

#ifdef __cplusplus
extern "C" {
#endif

/* the reader's row flags (nearbit.streams.stream.FLAG_*) */
#define NB_FLAG_NAN 1u       /* a NaN or inf reading */
#define NB_FLAG_SATURATED 2u /* a reading at the sensor's range */
#define NB_FLAG_GAP 4u       /* samples were lost before this row */
#define NB_FLAG_OUTLIER 8u   /* set by the screen: a reading no motion explains */

/* the row's status: bits in the order the Python status joins its reasons with '+'
 * (flag_reasons, then KF1's status, then _Rows.status's tests); no bit: 'ok' */
#define NB_CHAIN_ST_NAN_READING 1u      /* 'nan_reading' */
#define NB_CHAIN_ST_SATURATED 2u        /* 'saturated' */
#define NB_CHAIN_ST_TIME_GAP 4u         /* 'time_gap' */
#define NB_CHAIN_ST_OUTLIER 8u          /* 'outlier' */
#define NB_CHAIN_ST_WARM_UP 16u         /* 'warm_up' (KF1) */
#define NB_CHAIN_ST_PREDICTED 32u       /* 'predicted' (KF1) */
#define NB_CHAIN_ST_MAG_DISTURBED 64u   /* 'mag_disturbed' (KF1) */
#define NB_CHAIN_ST_NO_HEADING 128u     /* 'no_heading' (KF1) */
#define NB_CHAIN_ST_NEAR_VERTICAL 256u  /* 'near_vertical' (KF1 ok) */
#define NB_CHAIN_ST_ALONG_FIELD 512u    /* 'along_field' (KF1 ok) */
#define NB_CHAIN_ST_TRAJECTORY_LAG 1024u /* 'trajectory_lag' (KF1 ok) */
#define NB_CHAIN_ST_MAG_DEAD_AXIS 2048u /* 'mag_dead_axis' */
#define NB_CHAIN_NSTATUS 12

/* the screen's limits (nearbit.api.GROSS_*) */
#define NB_CHAIN_GROSS_ACC_G 60.0
#define NB_CHAIN_GROSS_MAG_FACTOR 4.0
#define NB_CHAIN_GROSS_GYRO_RAD_S 60.0

/* Every setting of the chain: the stages' (PaperSettings' sub-tables), the chain's own
 * (PaperSettings' top-level fields) and the reference field (ReferenceField) with the
 * accelerometers' radial offset. The chain's own and the reference are a configuration
 * record in double in both builds (as KF1's settings): nb_chain_init converts them once. */
typedef struct {
    nb_m8_settings m8;             /* [paper.magnetic] */
    nb_m3_settings m3;             /* [paper.rotation] (offset_m: taken from accel_offset_m) */
    nb_m2_settings m2;             /* [paper.accel_assist] */
    nb_kf1_settings kf1;           /* [paper.kf1] (mag_dip_sigma_deg combined at init, below) */
    nb_kf2_settings kf2;           /* [paper.kf2] */
    nb_kf3_settings kf3;           /* [paper.kf3] */
    nb_toolface_settings toolface; /* [paper.toolface] */
    double rest_rpm;               /* slower than this (rpm) with ... */
    double rest_vibration_g;       /* ... vibration below this (g): at rest (KF2) */
    double reopen_correction_ut;   /* a change of the M8 correction worth this (uT) reopens KF1 */
    double accel_bias_ms2;         /* 1 sigma of the unestimated accelerometer bias, m/s^2 */
    double mag_misalignment_deg;   /* 1 sigma of the fluxgate-accelerometer misalignment, deg */
    int32_t use_kf3;               /* 1: KF3's inclination and azimuth; 0: KF1's */
    int32_t screen;                /* 1: the api's NaN / gross-error screen runs in the step */
    /* the reference field */
    double total_ut;               /* F, uT (no default: NaN) */
    double dip_deg;                /* dip, deg, down positive (no default: NaN) */
    double declination_deg;        /* deg, east positive */
    double gravity;                /* m/s^2 */
    double dip_sigma_deg;          /* 1 sigma of the dip (NaN: None, KF1's mag_dip_sigma_deg) */
    double accel_offset_m[2];      /* (rx, ry) of the accelerometers from the axis, m */
} nb_chain_settings;

#define NB_CHAIN_SETTINGS_DEFAULT                                                                          \
    {NB_M8_SETTINGS_DEFAULT, NB_M3_SETTINGS_DEFAULT, NB_M2_SETTINGS_DEFAULT, NB_KF1_SETTINGS_DEFAULT,      \
     NB_KF2_SETTINGS_DEFAULT, NB_KF3_SETTINGS_DEFAULT, NB_TOOLFACE_SETTINGS_DEFAULT, 3.0, 0.05, 1.0, 0.003, \
     0.1, 1, 1, NAN, NAN, 0.0, 9.80665, NAN, {0.0, 0.0}}

/* One sample as the reader gives it. */
typedef struct {
    nb_stamp t;     /* s */
    nb_real acc[3]; /* m/s^2 */
    nb_real mag[3]; /* uT */
    nb_real gyr[3]; /* rad/s */
    nb_real md;     /* measured depth, m (NaN: unknown) */
    uint32_t flags; /* NB_FLAG_* of the reader */
} nb_chain_sample;

/* One row of the result: PaperPipeline's columns (_Rows.columns_deg) and the status. */
typedef struct {
    nb_stamp t;         /* time_s */
    nb_real inc, azi, gtf, mtf; /* inc_deg, azi_deg, gtf_deg, mtf_deg (NaN: none) */
    nb_real md;         /* md_m (NaN until a depth has been known) */
    nb_real sig[4];     /* inc/azi/gtf/mtf_sigma_deg */
    nb_real inc1, azi1, gtf1; /* inc_kf1_deg, azi_kf1_deg, gtf_kf1_deg (wrapped to [0, 360)) */
    nb_real rop;        /* rop_m_per_h */
    nb_real corr[4];    /* mag_offset_x_ut, mag_offset_y_ut, mag_scale_x, mag_scale_y */
    int32_t mag_corrected; /* 1: an M8 fit is in use */
    uint32_t status;    /* NB_CHAIN_ST_* (0: 'ok') */
    uint32_t flags;     /* the row's flags after the screen (NB_FLAG_*) */
} nb_chain_row;

/* The chain's whole state: every stage's state and the chain's own. */
typedef struct {
    nb_m8_state m8;
    nb_m3_state m3;
    nb_m2_state m2;
    nb_kf1_state kf1;
    nb_kf2_state kf2;
    nb_stations_state stations;
    nb_toolface_state toolface;
    nb_real m_n[3];        /* reference field, NED, uT */
    nb_real g;             /* gravity, m/s^2 */
    nb_real total;         /* F, uT */
    nb_real declination;   /* rad */
    nb_real tilt_floor;    /* accel_bias_ms2 / g, rad */
    nb_real heading_floor; /* mag_misalignment_deg, rad */
    nb_real rest_rpm;
    nb_real rest_var3;     /* 3 (rest_vibration_g g)^2, (m/s^2)^2 */
    nb_real reopen_thr;    /* reopen_correction_ut */
    nb_real min_rpm;       /* M8's: rotating at or above this */
    nb_real gross_acc;     /* 60 g */
    nb_real gross_mag;     /* 4 F */
    nb_real corr_prev[4];  /* the correction KF1 was last reopened on */
    nb_time t_prev;        /* the previous sample's time (NaN: none) */
    int32_t have_corr_prev;
    int32_t md_known_ever; /* a depth has been known */
    int32_t use_kf3;
    int32_t screen;
    int32_t m8_off;        /* M8's method is off: the fluxgates are always trusted */
    int32_t m3_active;     /* the accelerometer offset is not zero */
} nb_chain_state;

/* Start a chain (settings NULL: the defaults, which lack the reference field: give one). */
void nb_chain_init(nb_chain_state *st, const nb_chain_settings *settings);

/* One sample: the row PaperPipeline.batch gives for it (after the api's screen). */
void nb_chain_step(nb_chain_state *st, const nb_chain_sample *in, nb_chain_row *out);

/* The status bits' names, in order of the bits (bit i: names[i]). */
const char *nb_chain_status_name(int bit);

#ifdef __cplusplus
}
#endif

#endif /* NB_CHAIN_H */
