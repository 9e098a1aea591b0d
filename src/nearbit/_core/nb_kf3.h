/*
 * nb_kf3: the compiled core of nearbit's KF3 trajectory filter and its station driver
 * (nearbit.fusion.kf3.TrajectoryUKF and nearbit.fusion.pipeline.StationDriver).
 *
 * KF3 (seed section 2.3, eq. 18-24) is a UKF on x = (I_k, A_k, I_k-1, A_k-1), the inclination
 * and azimuth of the last two stations (rad), with a constant-curvature process model: the
 * tool axis stays on the great circle through t(k-1), t(k) and turns at a constant rate per
 * unit arc length. With the dogleg gamma between t(k-1) and t(k) (eq. 19) and
 * dgamma = gamma * ds(k+1)/ds(k) (eq. 20),
 *
 *     t(k+1) = [sin(gamma + dgamma) t(k) - sin(dgamma) t(k-1)] / sin(gamma)
 *
 * (as gamma -> 0 its limit (1 + rho) t(k) - rho t(k-1), rho = ds(k+1)/ds(k), normalised).
 * Eq. (21)-(22) of the seed are misprinted (docs/seed-deviations.md); this recursion is what the
 * Python reference implements. Sigma points from the Cholesky factor of c P (c = n + lambda,
 * alpha 1, beta 2, kappa 0), with an eigen-decomposition fallback (a Jacobi solver of the
 * symmetric 4x4 here, numpy.linalg.eigh there) when P is not numerically positive definite;
 * circular means and residuals of the azimuths; when the depth has not moved since the last
 * station (ds <= 0 with depth as arc length) the same station is measured again; the
 * measurement (I, A) is linear in the state: a plain 2x2 KF update in Joseph form.
 *
 * The station driver feeds KF3 with stations from KF1's per-sample angles (mean axis vector
 * over the station interval, KF1's last 1 sigma as the noise), spaced station_spacing_m in
 * measured depth when the depth is known or station_spacing_s in time, with a time filter
 * that hands its state to the depth filter once the depth becomes known, and carries KF3's
 * estimate to every sample by extrapolating the arc from the last station (causal).
 *
 * The Python classes are the reference; this core follows them operation by operation and
 * tests/test_core_kf3.py holds the two together (1e-9 rad in the double build). Where the
 * Python per-sample StationDriver.update and its batch could differ, this core follows batch
 * (its rows are what the pipeline's batch path produces).
 *
 * Plain C99 in nb_real (double, or float with -DNB_SINGLE; absolute times nb_time, nb_real.h),
 * no heap, no static mutable data: every quantity lives in the caller's structs, which can be
 * copied, saved and restored with memcpy. Only <math.h>.
 *
 * Units: angles rad (inclination from vertical down, azimuth from north, [0, 2 pi)), their
 * 1 sigma rad, measured depth m, time s; arc length is m for a depth filter, s for a time
 * filter; settings in the units their names say (deg, m, s).
 */
#ifndef NB_KF3_H
#define NB_KF3_H

#include "nb_real.h"

#ifdef __cplusplus
extern "C" {
#endif

/* The fields and defaults of TrajectoryFilterSettings. */
typedef struct {
    nb_real station_spacing_m;           /* a station every this much depth (depth known) ... */
    nb_real station_spacing_s;           /* ... or every this many seconds, whichever first */
    nb_real curvature_sigma_deg_per_30m; /* 1 sigma departure from constant curvature per 30 m */
    nb_real curvature_sigma_deg_per_s;   /* ... plus this per second */
    nb_real min_measurement_sigma_deg;   /* floor of the station measurement noise */
} nb_kf3_settings;

#define NB_KF3_SETTINGS_DEFAULT {NB_R(1.0), NB_R(1.0), NB_R(3.0), NB_R(0.2), NB_R(0.05)}

/* One trajectory UKF. Members mirror the Python attributes (x, P, n_stations, last_ds,
 * use_depth, s); public so the state can be inspected and saved/restored as a block. */
typedef struct {
    nb_kf3_settings s;
    nb_real x[4];       /* (I_k, A_k, I_k-1, A_k-1), rad (NaN before the first station) */
    nb_real P[4][4];    /* covariance, rad^2 */
    nb_real last_ds;    /* arc length of the last interval (NaN: unknown) */
    int32_t n_stations; /* stations taken */
    int32_t use_depth;  /* 1: arc length is depth (m); 0: time (s) */
} nb_kf3_state;

/* Start a filter (settings NULL: the defaults). */
void nb_kf3_init(nb_kf3_state *st, const nb_kf3_settings *settings, int use_depth);

/* Add one station ds (arc-length units) and dt (s) after the previous one, measured
 * (inc, azi) with 1 sigma (sig_inc, sig_azi), all rad (TrajectoryUKF.station). */
void nb_kf3_station(nb_kf3_state *st, nb_real ds, nb_real dt, nb_real inc, nb_real azi, nb_real sig_inc,
                    nb_real sig_azi);

/* (inc, azi) carried ds_since beyond the last station along the arc (NaN before any
 * station; TrajectoryUKF.extrapolate). */
void nb_kf3_extrapolate(const nb_kf3_state *st, nb_real ds_since, nb_real *inc, nb_real *azi);

/* The sigma points of the state (TrajectoryUKF._sigma_points): x, x + L[:, i], x - L[:, i]
 * with L L^T = c P (Cholesky; returns 1) or, P not numerically positive definite, from the
 * eigen-decomposition of (P + P^T) / 2, eigenvalues floored at 1e-18 (returns 0). */
int nb_kf3_sigma_points(const nb_kf3_state *st, nb_real pts[9][4]);

/* The helpers of nearbit.fusion.kf3, one vector / one row at a time. */
void nb_kf3_axis(nb_real inc, nb_real azi, nb_real t[3]);
void nb_kf3_angles_of(const nb_real t[3], nb_real *inc, nb_real *azi);
nb_real nb_kf3_dogleg(const nb_real t0[3], const nb_real t1[3]);
void nb_kf3_constant_curvature_step(const nb_real t_prev[3], const nb_real t_cur[3], nb_real ratio,
                                    nb_real out[3]);
/* One row of extrapolate_arc: state x (I_k, A_k, I_k-1, A_k-1), ds(k) = last_ds. */
void nb_kf3_extrapolate_arc(const nb_real x[4], nb_real last_ds, nb_real ds_since, nb_real *inc, nb_real *azi);

/* Which filter the station driver runs. */
#define NB_STATIONS_NONE 0  /* no station yet (no sample with finite angles) */
#define NB_STATIONS_DEPTH 1 /* stations spaced in depth (ukf_depth) */
#define NB_STATIONS_TIME 2  /* stations spaced in time (ukf_time), until the depth is known */

/* The part of extrapolate_arc that depends on the state alone (the station driver keeps it
 * from one row to the next while the carried state is the same). */
typedef struct {
    nb_real x[4];      /* the carried state (I_k, A_k, I_k-1, A_k-1) these are of (NaN: none) */
    nb_real t_cur[3];  /* axis of (I_k, A_k) */
    nb_real t_prev[3]; /* axis of (I_k-1, A_k-1) */
    nb_real g;         /* the dogleg between them, rad */
    nb_real sin_g;     /* sin(g), sin(1) where g <= 1e-9 (then unused) */
} nb_kf3_arc;

/* The station driver (StationDriver): both filters and the station bookkeeping. */
typedef struct {
    nb_kf3_state ukf_depth;
    nb_kf3_state ukf_time;
    nb_real sum[3];     /* sum of the axis vectors since the last station */
    nb_real sig_inc;    /* the last finite sample's 1 sigma, rad (NaN: none yet) */
    nb_real sig_azi;
    nb_real md_station; /* depth at the last station, m (NaN: unknown) */
    nb_time t_station;  /* time of the last station, s (NaN: none) */
    int32_t n;          /* samples in sum (32 bits: the count is converted to nb_real, and a
                         * 64-bit one links the soft-float conversion on a 32-bit target) */
    int32_t active;     /* NB_STATIONS_NONE / _DEPTH / _TIME */
    nb_kf3_arc arc;     /* the extrapolation's state part for the active filter (a cache) */
} nb_stations_state;

/* Start a driver (settings NULL: the defaults). */
void nb_stations_init(nb_stations_state *st, const nb_kf3_settings *settings);

/* One sample: time t (s), measured depth md (m, NaN when unknown), KF1's (inc, azi) (rad, NaN
 * when none) and their 1 sigma (rad). Writes KF3's (inc, azi) carried to this sample (NaN
 * before any station): the row StationDriver.batch gives (= StationDriver.update). */
void nb_stations_step(nb_stations_state *st, nb_time t, nb_real md, nb_real inc, nb_real azi, nb_real sig_inc,
                      nb_real sig_azi, nb_real *inc_out, nb_real *azi_out);

/* The filter the driver runs (NULL before the first station). */
const nb_kf3_state *nb_stations_active(const nb_stations_state *st);

#ifdef __cplusplus
}
#endif

#endif /* NB_KF3_H */
