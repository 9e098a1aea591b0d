/*
 * nb_angles: the angle arithmetic of nearbit's real-time chain, in plain C99.
 *
 * What the chain needs after the filters, per sample, each function the port of the Python
 * reference named in its comment (the Python is the reference; this core follows it
 * operation by operation and tests/test_core_angles.py holds the two together):
 *
 *  - rotations (nearbit.conventions.rotations, docs/conventions.md): C_bn(q) of the seed's eq. (1)
 *    for a Hamilton quaternion, scalar first, rotating tool to NED; the Hamilton product; the
 *    exact exponential of a rotation vector; (I, A, T) by the ISCWSA read-back of C_bn
 *    (cos I = C22, A = atan2(C12, C02), T = atan2(-C20, -C21));
 *  - the classic static-survey formulas (nearbit.conventions.formulas.survey_angles: inc,
 *    magnetic azimuth, GTF, MTF, Gtotal, Btotal, dip) and the toolface offset
 *    Delta = GTF - MTF = atan2(-sin A, cos I cos A - tan(dip) sin I) (seed eq. 25, in our
 *    conventions);
 *  - KF1's angles and their 1 sigma (nearbit.fusion.kf1.angle_sigmas and the first lines of
 *    PaperPipeline._finish): the larger of the Jacobian's J P J^T (J in closed form, from the
 *    vertical and the field in the tool frame) and, where trace P > NB_UT_MIN_TRACE_RAD2, the
 *    unscented transform of the body-frame attitude error (six sigma points +-sqrt(3) L_j, L
 *    the lower Cholesky factor of P + 1e-12 trace(P) I), plus the tilt floor (an unmodelled
 *    tilt error added about the two axes normal to gravity);
 *  - M7, the dynamic gravity toolface GTF = MTF + Delta(I, A_mag, dip) (seed eq. 25-26,
 *    nearbit.fusion.toolface: near_vertical, along_field, dynamic_toolface, DynamicToolface);
 *  - the direct method's per-row logic (nearbit.fusion.direct.process_direct and
 *    DirectSurvey): angles with the declination, near vertical, along the field, not at rest
 *    and survey QC (nearbit.survey.qc.QCTolerances), reasons as a bit mask.
 *
 * Units: angles rad (azimuth and toolfaces in [0, 2 pi), inclination in [0, pi]), gravity
 * m/s^2, field uT, gyro rad/s; settings in degrees / mg / nT where the Python dataclass has
 * them. Every function is per sample and allocation-free; NaN travels as in numpy.
 * Only <math.h>; computes in nb_real (double, or float with -DNB_SINGLE, see nb_real.h).
 */
#ifndef NB_ANGLES_H
#define NB_ANGLES_H

#include "nb_real.h"

#ifdef __cplusplus
extern "C" {
#endif

/* ------------------------------------------------------------------ rotations, formulas */

/* numpy's np.mod(a, b): floored remainder with the sign of b (it can return b itself for a
 * tiny negative a, as numpy does). */
nb_real nb_mod(nb_real a, nb_real b);

/* formulas.wrap_2pi: a in [0, 2 pi) (np.mod, and exactly 2 pi taken as 0). */
nb_real nb_wrap_2pi(nb_real a);

/* rotations.quat_multiply: out = p (x) q, Hamilton, scalar first (out may alias p or q). */
void nb_quat_multiply(const nb_real p[4], const nb_real q[4], nb_real out[4]);

/* rotations.dcm_from_quat: C_bn(q), eq. (1), row-major: c[3 row + col]. */
void nb_dcm_from_quat(const nb_real q[4], nb_real c[9]);

/* rotations.quat_from_rotvec: the exact exponential of rv (rad), Taylor below 1e-4 rad. */
void nb_quat_from_rotvec(const nb_real rv[3], nb_real q[4]);

/* rotations.angles_from_dcm: inclination, azimuth, gravity toolface (rad) of C_bn. */
void nb_angles_from_dcm(const nb_real c[9], nb_real *inc, nb_real *azi, nb_real *gtf);

/* rotations.angles_from_quat: (I, A, T) of q via C_bn(q). */
void nb_angles_from_quat(const nb_real q[4], nb_real *inc, nb_real *azi, nb_real *gtf);

/* formulas.toolface_offset: Delta = GTF - MTF (rad, [0, 2 pi)) from I, magnetic A, dip. */
nb_real nb_toolface_offset(nb_real inc, nb_real azi_mag, nb_real dip);

/* formulas.survey_angles of one reading g (any unit), b (any unit). */
typedef struct {
    nb_real inc;     /* rad, [0, pi] */
    nb_real azi_mag; /* rad, [0, 2 pi) */
    nb_real gtf;     /* rad, [0, 2 pi) */
    nb_real mtf;     /* rad, [0, 2 pi) */
    nb_real gtotal;  /* |g| */
    nb_real btotal;  /* |b| */
    nb_real dip;     /* rad, down positive */
} nb_survey;

void nb_survey_angles(const nb_real g[3], const nb_real b[3], nb_survey *out);

/* ------------------------------------------------------------------ KF1's angles and sigma */

/* PaperPipeline._finish: out = (inc, azi, gtf, mtf) of KF1's attitude q, with
 * mtf = mod(atan2(hm0, hm1), 2 pi), hm = C_bn^T m_n (m_n: reference field NED, uT). */
void nb_attitude_angles(const nb_real q[4], const nb_real m_n[3], nb_real out[4]);

/* kf1.UT_MIN_TRACE_RAD2: 3 x (3 deg)^2 */
#define NB_UT_MIN_TRACE_RAD2 \
    (NB_R(3.0) * ((NB_R(3.0) * (NB_PI / NB_R(180.0))) * (NB_R(3.0) * (NB_PI / NB_R(180.0)))))

/* the finite-difference step angle_sigmas took before its Jacobian was in closed form (rad):
 * unused, kept for the callers of nb_angle_sigmas (the same in both builds) */
#define NB_ANGLE_SIGMAS_EPS NB_R(1e-6)

/* kf1._SIN_MIN: the Jacobian's sine of the angle between the tool axis and the vertical
 * (azimuth, GTF) or the field (MTF) is taken as at least this where it divides: at the
 * singular points the sigma are large (1e9 x the tilt's) but finite, also in float */
#define NB_ANGLE_SIN_MIN NB_R(1e-9)

/* kf1._CHOL_JITTER: the sigma points are sqrt(3) x the Cholesky factor of P + this x trace(P)
 * x I, a ridge that makes a semidefinite P factor alike here and in LAPACK (in the single build
 * it is below float's rounding: a semidefinite P there may go to the eigen square root) */
#define NB_CHOL_JITTER NB_R(1e-12)

/* kf1.TILT_FLOOR_MIN_COS_DIP: the tilt floor holds cos(dip) at no less than this */
#define NB_TILT_FLOOR_MIN_COS_DIP NB_R(1e-3)

/* kf1.angle_sigmas for one row: sig = 1 sigma (rad) of (inc, azi, gtf, mtf) from the attitude
 * q and the covariance P (3x3 row-major, rad^2, of the body-frame error dtheta, q_true = q (x)
 * Exp(dtheta)), the reference field m_n (NED, uT) and tilt_floor_rad (1 sigma of an
 * unmodelled tilt, 0: none). eps: unused (pass NB_ANGLE_SIGMAS_EPS or anything; the Jacobian
 * is in closed form). A q with a NaN component gives NaN. At the singular points (the axis
 * vertical or upside down: azimuth and GTF; along the field: MTF) the sigma stay finite: the
 * dividing sine is held at NB_ANGLE_SIN_MIN. */
void nb_angle_sigmas(const nb_real q[4], const nb_real P[9], const nb_real m_n[3], nb_real eps,
                     nb_real tilt_floor_rad, nb_real heading_floor_rad, nb_real sig[4]);

/* Lower Cholesky factor of a symmetric 3x3 (row-major; only the lower triangle is read):
 * a = l l^T, l[3 r + c] zero above the diagonal. Returns 0, or -1 where a pivot is not
 * positive (or NaN), as LAPACK's potrf (l then NaN). */
int nb_chol3(const nb_real a[9], nb_real l[9]);

/* Eigen-decomposition of a symmetric 3x3 by cyclic Jacobi rotations: a = V diag(w) V^T
 * (row-major 3x3 arrays), column j of v (v[3 r + j]) the eigenvector of w[j] (ascending order; signs arbitrary). Only the upper
 * triangle of a is read. Returns the number of sweeps, or -1 if it did not converge (NaN or
 * Inf in a: w and v are then NaN). angle_sigmas' square root of a P Cholesky rejects. */
int nb_eigh3(const nb_real a[9], nb_real w[3], nb_real v[9]);

/* ------------------------------------------------------------------ M7: dynamic toolface */

/* toolface.VERTICAL_SIGMAS: inclination within this many of its own sigma of zero */
#define NB_VERTICAL_SIGMAS NB_R(4.0)

/* toolface.near_vertical: I < max(vertical_inc_rad, 4 inc_sigma) (inc_sigma NaN: the
 * threshold alone; NaN I: 0). */
int nb_near_vertical(nb_real inc, nb_real inc_sigma, nb_real vertical_inc_rad);

/* toolface.along_field: the tool axis within the angle whose cosine is cos_along of the
 * field (either way): |sin I cos A cos dip + cos I sin dip| > cos_along. */
int nb_along_field(nb_real inc, nb_real azi_mag, nb_real dip, nb_real cos_along);

/* ToolfaceSettings */
typedef struct {
    nb_real vertical_inc_deg; /* below this inclination no azimuth or GTF */
    nb_real along_field_deg;  /* tool axis this close to the field: no MTF or Delta */
} nb_toolface_settings;

#define NB_TOOLFACE_SETTINGS_DEFAULT {NB_R(1.0), NB_R(3.0)}

/* DynamicToolface: the settings and the reference dip (no state changes per sample) */
typedef struct {
    nb_toolface_settings s;
    nb_real dip;          /* reference dip, rad */
    nb_real sin_dip, cos_dip, tan_dip;
    nb_real vertical_inc; /* radians(vertical_inc_deg) */
    nb_real cos_along;    /* cos(radians(along_field_deg)) */
} nb_toolface_state;

/* settings NULL: the defaults; dip_deg: the reference dip (deg, down positive). */
void nb_toolface_init(nb_toolface_state *st, const nb_toolface_settings *settings, nb_real dip_deg);

/* toolface.dynamic_toolface for one row: gtf = wrap(mtf + Delta(inc, azi_mag, dip)),
 * gtf_fallback where the axis is along the field, NaN near vertical (inc_sigma NaN: the
 * threshold alone). vertical and along (0/1) may be NULL. */
void nb_toolface_update(const nb_toolface_state *st, nb_real inc, nb_real azi_mag, nb_real mtf,
                        nb_real gtf_fallback, nb_real inc_sigma, nb_real *gtf, int *vertical, int *along);

/* ------------------------------------------------------------------ the direct method */

/* reasons of a direct-method row (process_direct's statuses, the stream's flag reasons apart) */
#define NB_DIRECT_NEAR_VERTICAL 1u /* 'near_vertical': no azimuth, no GTF */
#define NB_DIRECT_ALONG_FIELD 2u   /* 'along_field': no MTF */
#define NB_DIRECT_NOT_AT_REST 4u   /* 'not_at_rest': a gyro axis at or above rest_rate_rad_s (or NaN) */
#define NB_DIRECT_QC_FAIL 8u       /* 'qc_fail': |G|, |B| or dip outside the QC tolerances */
#define NB_DIRECT_UNUSABLE 16u     /* the row is flagged NaN/saturated: no angles, no other reason */

/* ToolfaceSettings, QCTolerances and direct.REST_RATE_RAD_S */
typedef struct {
    nb_real vertical_inc_deg; /* 1.0 */
    nb_real along_field_deg;  /* 3.0 */
    nb_real gravity_mg;       /* 3.0: |Gtotal - g| tolerance, mg */
    nb_real total_field_nt;   /* 300.0: |Btotal - F| tolerance, nT */
    nb_real dip_deg;          /* 0.45: |dip - reference dip| tolerance, deg */
    nb_real rest_rate_rad_s;  /* 0.03: at rest when every gyro axis is below this */
} nb_direct_settings;

#define NB_DIRECT_SETTINGS_DEFAULT {NB_R(1.0), NB_R(3.0), NB_R(3.0), NB_R(300.0), NB_R(0.45), NB_R(0.03)}

/* standard gravity of streams.stream.G_STANDARD (1 mg = 1e-3 of it), m/s^2 */
#define NB_G_STANDARD NB_R(9.80665)

typedef struct {
    nb_direct_settings s;
    nb_real declination;    /* rad */
    nb_real gravity;        /* reference gravity, m/s^2 */
    nb_real total_ut;       /* reference total field, uT */
    nb_real dip_deg;        /* reference dip, deg */
    nb_real dip;            /* radians(dip_deg) */
    nb_real vertical_inc;   /* radians(vertical_inc_deg) */
    nb_real cos_along;      /* cos(radians(along_field_deg)) */
    nb_real gravity_tol;    /* gravity_mg * 1 mg, m/s^2 */
} nb_direct_state;

/* settings NULL: the defaults; the reference field: declination (deg), gravity (m/s^2),
 * total field (uT) and dip (deg). */
void nb_direct_init(nb_direct_state *st, const nb_direct_settings *settings, nb_real declination_deg,
                    nb_real gravity, nb_real total_ut, nb_real dip_deg);

/* DirectSurvey.update: out = (inc, azi = mod(azi_mag + declination, 2 pi), gtf, mtf) of one
 * reading, no checks. */
void nb_direct_angles(const nb_direct_state *st, const nb_real acc[3], const nb_real mag[3], nb_real out[4]);

/* process_direct for one row: out = (inc, azi, gtf, mtf) in rad, NaN where process_direct
 * reports none (unusable row: all; near vertical: azi, gtf; along the field: mtf); returns the
 * NB_DIRECT_* reasons. unusable: the row is flagged NaN or saturated. */
unsigned nb_direct_row(const nb_direct_state *st, const nb_real acc[3], const nb_real mag[3],
                       const nb_real gyr[3], int unusable, nb_real out[4]);

#ifdef __cplusplus
}
#endif

#endif /* NB_ANGLES_H */
