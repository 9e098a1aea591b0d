/*
 * nb_real: the one real type of nearbit's compiled core, and its time types.
 *
 * Every stage (nb_*.c) computes in nb_real, chosen when the core is compiled: double by
 * default (the host build, which follows the Python reference to 1e-9 degrees), float with
 * -DNB_SINGLE (the firmware build for an FPU such as the Cortex-M4F's, which has single
 * precision only).
 *
 * Times. A time stamp at the interface (nb_chain_sample.t, the batch functions' time arrays)
 * is nb_stamp: seconds in double in both builds. Inside, the stages keep absolute times (and
 * the drilling-time clocks) as nb_time and compute with differences of them:
 *   - the double build: nb_time is double, the stamp itself, and every macro below is the
 *     plain double expression (t - t0, isfinite, ...): bit for bit the reference's;
 *   - the single build: nb_time is int64 fixed point, NB_TIME_BITS (28) fractional bits, i.e.
 *     ticks of 2^-28 s (3.7 ns) over +-2^35 s (1,089 years: Unix times fit). A float cannot
 *     hold absolute times (a day at 100 Hz in float seconds is 0.008 s per ulp, near the 0.01 s
 *     step), and double arithmetic is soft-float on a single-precision FPU (2.5 KB of libgcc and
 *     slow). nb_time_of turns a double stamp into ticks with integer operations on its bits
 *     (rounded to the nearest tick: at most 1.9 ns off), differences are exact int64
 *     subtractions, and nb_tsec turns a difference into float seconds from its whole seconds
 *     and its fraction, each converted exactly (up to 2^24 s, 194 days, of difference), added
 *     with one rounding: a step of 0.005 s comes out as accurately as a float can hold it, the
 *     same after days of run as at the start. A time not set (NaN in the double build) is
 *     NB_TIME_NONE; a difference with it is NaN seconds, as in the double build.
 *
 * Only <math.h> is used. Write real literals as NB_R(1.5) so the single build does not
 * promote to double (it is compiled with -Wdouble-promotion).
 */
#ifndef NB_REAL_H
#define NB_REAL_H

#include <math.h>
#include <stdint.h>

/* a time stamp at the interface, seconds (double in both builds) */
typedef double nb_stamp;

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

#ifdef NB_SINGLE
/* nb_time: int64 ticks of 2^-NB_TIME_BITS s (see the top) */
typedef int64_t nb_time;
#define NB_TIME_BITS 28
#define NB_TIME_ONE ((nb_time)1 << NB_TIME_BITS)
#define NB_TIME_NONE INT64_MIN
#define NB_TZERO ((nb_time)0)
#define nb_time_set(t) ((t) != NB_TIME_NONE)

/* the stamp s (seconds, double) as ticks, from its bits (no floating-point operation): NaN and
 * infinities, and beyond 2^35 s, are NB_TIME_NONE; rounded to the nearest tick */
static inline nb_time nb_time_of(nb_stamp s) {
    union { nb_stamp d; uint64_t u; } b;
    uint64_t m;
    int e;
    nb_time v;
    b.d = s;
    e = (int)((b.u >> 52) & 0x7ffu);
    if (e == 0x7ff) return NB_TIME_NONE;
    if (e == 0) return NB_TZERO; /* zero or subnormal: below a tick */
    m = (b.u & ((UINT64_C(1) << 52) - 1u)) | (UINT64_C(1) << 52); /* |s| = m 2^(e - 1075) */
    e -= 1075 - NB_TIME_BITS;                                     /* ticks = m 2^e */
    if (e > 10) return NB_TIME_NONE;                              /* m 2^e >= 2^63 */
    if (e >= 0)
        v = (nb_time)(m << e);
    else if (e < -53)
        v = NB_TZERO; /* below half a tick (m < 2^53) */
    else
        v = (nb_time)((m + (UINT64_C(1) << (-e - 1))) >> -e);
    return (b.u >> 63) ? -v : v;
}

/* a double (a setting of a configuration record, double in both builds) as float, from its
 * bits in 32-bit words (the cast would link libgcc's soft-float conversion): rounded to the
 * nearest, ties to even, as the cast, over the float's normal range, infinities and NaN
 * (quiet); beyond it +-infinity, as the cast; below it (|x| < 2^-126, 1.2e-38, no setting's
 * value) +-0, where the cast would give a float subnormal */
static inline float nb_real_of_double(double x) {
    union { double d; uint64_t u; } b;
    union { float f; uint32_t u; } r;
    uint32_t hi, lo, rem;
    int e;
    b.d = x;
    hi = (uint32_t)(b.u >> 32);
    lo = (uint32_t)b.u;
    r.u = hi & 0x80000000u;
    e = (int)((hi >> 20) & 0x7ffu);
    if (e == 0x7ff) { /* infinity, NaN */
        r.u |= 0x7f800000u | ((hi & 0xfffffu) != 0u || lo != 0u ? 0x400000u : 0u);
        return r.f;
    }
    e -= 1023 - 127; /* the float's biased exponent */
    if (e >= 0xff) {
        r.u |= 0x7f800000u;
        return r.f;
    }
    if (e <= 0) return r.f;
    /* 23 bits of mantissa (20 of hi, 3 of lo), the 29 below rounded; a carry out of the
     * mantissa goes into the exponent, as it should, up to infinity */
    r.u |= ((uint32_t)e << 23) | ((hi & 0xfffffu) << 3) | (lo >> 29);
    rem = lo & 0x1fffffffu;
    if (rem > 0x10000000u || (rem == 0x10000000u && (r.u & 1u))) r.u += 1u;
    return r.f;
}
#define NB_RD(x) nb_real_of_double(x)

/* a - b in ticks (NB_TIME_NONE if either is) */
static inline nb_time nb_tsub(nb_time a, nb_time b) {
    return (a == NB_TIME_NONE || b == NB_TIME_NONE) ? NB_TIME_NONE : a - b;
}

/* a duration in ticks as float seconds: whole seconds and fraction each exact in float (below
 * 2^24 s), one rounding in their sum; NB_TIME_NONE is NaN */
static inline nb_real nb_tsec(nb_time d) {
    nb_time q, r;
    if (d == NB_TIME_NONE) return NB_NAN;
    q = d / NB_TIME_ONE; /* toward zero; r has d's sign, |r| < 2^28 */
    r = d - q * NB_TIME_ONE;
    return (nb_real)(int32_t)q + (nb_real)(int32_t)r * (NB_R(1.0) / (nb_real)NB_TIME_ONE);
}

/* duration d >= x seconds (x nb_real), compared in float seconds */
#define nb_tge(d, x) (nb_tsec(d) >= (x))
/* max(d, 0) of a duration (NB_TIME_NONE counts as 0) */
#define nb_tmax0(d) ((d) < NB_TZERO ? NB_TZERO : (d))
#else
typedef double nb_time;
#define NB_TIME_NONE ((nb_time)NAN)
#define NB_TZERO 0.0
#define NB_TIME_ONE 1.0
#define nb_time_set(t) isfinite(t)
#define nb_time_of(s) ((nb_time)(s))
#define nb_tsub(a, b) ((a) - (b))
#define nb_tsec(d) ((nb_real)(d))
#define nb_tge(d, x) ((d) >= (nb_time)(x))
/* a double setting as nb_real */
#define NB_RD(x) ((nb_real)(x))
/* max(d, 0) as Python's max (a NaN d is kept) */
#define nb_tmax0(d) ((0.0 > (d)) ? 0.0 : (d))
#endif

/* t - t0 in seconds (nb_real; NaN if either is not set) */
#define nb_tdiff(t, t0) nb_tsec(nb_tsub((t), (t0)))

#endif /* NB_REAL_H */
