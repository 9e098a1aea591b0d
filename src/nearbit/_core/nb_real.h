/*
 * nb_real: the one real type of nearbit's compiled core.
 *
 * Every stage (nb_*.c) computes in nb_real, chosen when the core is compiled: double by
 * default (the host build, which follows the Python reference to 1e-9 degrees), float with
 * -DNB_SINGLE (the firmware build for an FPU such as the Cortex-M4F's, which has single
 * precision only). Times stay nb_time (double) in both: a float holds 10 days in seconds only
 * to 0.06 s, so stages take absolute times as nb_time and compute with differences.
 *
 * Only <math.h> is used. Write real literals as NB_R(1.5) so the single build does not
 * promote to double (it is compiled with -Wdouble-promotion).
 */
#ifndef NB_REAL_H
#define NB_REAL_H

#include <math.h>
#include <stdint.h>

typedef double nb_time;

#ifdef NB_SINGLE
typedef float nb_real;
#define NB_R(x) (x##f)
#define nb_sqrt sqrtf
#define nb_sin sinf
#define nb_cos cosf
#define nb_tan tanf
#define nb_atan2 atan2f
#define nb_asin asinf
#define nb_acos acosf
#define nb_exp expf
#define nb_log logf
#define nb_fabs fabsf
#define nb_floor floorf
#define nb_fmod fmodf
#define nb_hypot hypotf
#define nb_pow powf
#else
typedef double nb_real;
#define NB_R(x) (x)
#define nb_sqrt sqrt
#define nb_sin sin
#define nb_cos cos
#define nb_tan tan
#define nb_atan2 atan2
#define nb_asin asin
#define nb_acos acos
#define nb_exp exp
#define nb_log log
#define nb_fabs fabs
#define nb_floor floor
#define nb_fmod fmod
#define nb_hypot hypot
#define nb_pow pow
#endif

#define NB_PI NB_R(3.14159265358979323846)
#define NB_TWO_PI NB_R(6.28318530717958647692)
#define NB_NAN ((nb_real)NAN)

/* isfinite is a C99 macro of math.h and works for both types */
#define nb_isfinite(x) isfinite(x)

#endif /* NB_REAL_H */
