/*
 * nb_m8: the compiled core of nearbit's M8, the correction of x/y fluxgate interference from
 * one revolution (nearbit.fusion.magnetic.MagneticInterferenceCorrector; seed section 2.5,
 * eq. 27-33).
 *
 * While the tool turns, the radial fluxgate vector (Bx, By) of an undisturbed tool draws a
 * circle of radius sqrt(F^2 - Bz^2) (eq. 27). Hard iron shifts its centre, soft iron along x
 * or y stretches it into an axis-aligned ellipse. Per window of revs_per_fit turns (counted
 * from the z gyro, integral of |w_z| dt) the stage estimates per-axis offsets c and radii r
 * and corrects
 *
 *     B' = (B - c) * r0 / r,   r0 = sqrt(F^2 - mean(Bz)^2)   (or the geometric mean of r)
 *
 * by the paper's max/min (c = (max + min)/2, r = (max - min)/2) or by the least-squares
 * axis-aligned ellipse -u^2 = beta v^2 + C u + D v + E, from its 4x4 normal equations solved
 * by Cholesky. A fit is kept when plausible (radius within radius_tolerance of r0, RMS
 * algebraic residual (x'^2 + y'^2 - r0^2) / (2 r0) under max_residual_ut); the accepted fits'
 * running mean (smoothing_fits) is the correction in use. A window over which Bz moved more
 * than max_bz_change_ut, or with a radial axis that did not vary (dead), is rejected; a window
 * of more than window_max samples is not fitted.
 *
 * Fixed size, streaming: per window only the count, its rotation, running min/max of Bx, By,
 * Bz and the moment sums of u = (Bx - Bx0)/F, v = (By - By0)/F, w = (Bz - Bz0)/F about the
 * window's first sample, scaled by the total field F so every sum is O(1) in single precision
 * too. A window is the samples since the previous fit trigger; it restarts on a stop, a gap
 * and a NaN-free non-rotating sample; NaN readings are skipped.
 *
 * The Python class is the reference; this core follows it operation by operation and
 * tests/test_core_m8.py holds the two together (1e-9 in the double build).
 *
 * Plain C99 in nb_real (double, or float with -DNB_SINGLE; times nb_time, nb_real.h), no heap,
 * no static mutable data: the whole state is the caller's nb_m8_state (copy it with memcpy).
 * Units: fluxgate uT, gyro rad/s, time s.
 */
#ifndef NB_M8_H
#define NB_M8_H

#include "nb_real.h"

#ifdef __cplusplus
extern "C" {
#endif

/* settings.method */
#define NB_M8_LSQ 0    /* 'lsq': least-squares ellipse */
#define NB_M8_MINMAX 1 /* 'minmax': the paper's max/min */
#define NB_M8_OFF 2    /* 'off': no correction */
/* settings.radius */
#define NB_M8_RADIUS_FIELD 0 /* 'field': r0 = sqrt(F^2 - mean(Bz)^2), eq. (27) */
#define NB_M8_RADIUS_MEAN 1  /* 'mean': r0 = geometric mean of the fitted semi-axes */
/* dead-axis bits (nb_m8_dead) */
#define NB_M8_DEAD_X 1
#define NB_M8_DEAD_Y 2

#define NB_M8_NSUM 13 /* moment sums: u v uu uv vv uuu uuv uvv vvv uuuu uuvv vvvv w */

/* The fields and defaults of MagneticCorrectionSettings. */
typedef struct {
    nb_real revs_per_fit;     /* turns per window */
    nb_real min_rpm;          /* slower than this the tool is not rotating */
    nb_real radius_tolerance; /* a fit's mean radius off r0 by more than this fraction: rejected */
    nb_real max_residual_ut;  /* a fit's RMS algebraic residual above this: rejected, uT */
    nb_real max_bz_change_ut; /* Bz moved more than this over the window: rejected, uT */
    nb_real dead_axis_ut;     /* a radial axis varying less than this over a turn is dead, uT */
    int32_t method;           /* NB_M8_LSQ, NB_M8_MINMAX, NB_M8_OFF */
    int32_t radius;           /* NB_M8_RADIUS_FIELD, NB_M8_RADIUS_MEAN */
    int32_t window_max;       /* a window of more samples than this is not fitted */
    int32_t smoothing_fits;   /* running mean over up to this many accepted fits (1: none) */
} nb_m8_settings;

#define NB_M8_SETTINGS_DEFAULT \
    {NB_R(1.0), NB_R(5.0), NB_R(0.35), NB_R(0.5), NB_R(1.0), NB_R(0.05), NB_M8_LSQ, NB_M8_RADIUS_FIELD, 8192, 8}

/* The stage's whole state. Members mirror the Python attributes; treat them as private and
 * use the functions below (public so the state can be saved and restored as a block). */
typedef struct {
    nb_m8_settings s;
    nb_real total;             /* F, uT */
    nb_real inv_total;         /* 1/F */
    /* the window */
    nb_real angle;             /* integral of |w_z| dt over it, rad */
    nb_real ref[3];            /* its first sample, uT */
    nb_real sum[NB_M8_NSUM];   /* moment sums of u, v, w */
    nb_real bmin[3], bmax[3];  /* running min/max of Bx, By, Bz, uT */
    /* the correction in use: B' = (B - offset) * scale on x and y; the running mean */
    nb_real corr[4];           /* offset_x, offset_y (uT), scale_x, scale_y */
    nb_time corr_time;         /* time of the last accepted fit (NaN: none) */
    nb_time t_last;            /* time of the last sample seen (NaN: none) */
    int32_t count;             /* samples in the window (stops at window_max + 1) */
    int32_t n_avg;             /* fits in the running mean */
    int32_t valid;             /* a fit has been accepted */
    int32_t dead;              /* NB_M8_DEAD_X | NB_M8_DEAD_Y, from the last window tested */
    int32_t n_fits;            /* accepted fits */
    int32_t n_rejected;        /* rejected windows */
} nb_m8_state;

/* Start a stage: settings (NULL: the defaults), total field F (uT). */
void nb_m8_init(nb_m8_state *st, const nb_m8_settings *settings, nb_real total_field_ut);

/* One sample at time t (s): fluxgates mag[3] (uT), z gyro omega_z (rad/s), dt (s) since the
 * previous sample (the rotation integrates |omega_z| dt), gap: samples were lost before this
 * one. Writes the corrected reading to out[3] (z untouched; out may be mag). */
void nb_m8_update(nb_m8_state *st, nb_time t, const nb_real mag[3], nb_real omega_z, nb_real dt, int gap,
                  nb_real out[3]);

/* Apply the correction in use to mag[3] (out may be mag). */
void nb_m8_apply(const nb_m8_state *st, const nb_real mag[3], nb_real out[3]);

/* Readers: the correction in use (offset_x, offset_y, scale_x, scale_y), returns 1 when
 * valid; the dead-axis bits. */
int nb_m8_correction(const nb_m8_state *st, nb_real corr[4]);
int nb_m8_dead(const nb_m8_state *st);

/* The fit's building blocks (used by nb_m8_update; exposed for tests). */
/* Solve the symmetric positive definite 4x4 a x = b by Cholesky; 0 when a pivot falls to
 * NB_M8_PIVOT_TOL of its diagonal element (singular), else 1. */
int nb_m8_solve4(const nb_real a[4][4], const nb_real b[4], nb_real x[4]);
/* Least-squares axis-aligned ellipse from the sums of n samples: centre (uc, vc), semi-axes
 * (ru, rv) in the units of u and v; 0 when degenerate. */
int nb_m8_ellipse(const nb_real sum[NB_M8_NSUM], int32_t n, nb_real fit[4]);

#define NB_M8_PIVOT_TOL NB_R(1e-9)

#ifdef __cplusplus
}
#endif

#endif /* NB_M8_H */
