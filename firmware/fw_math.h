/*
 * fw_math.h: the float transcendental functions the core needs (sinf, cosf, atan2f, asinf,
 * hypotf; for the whole chain also tanf, expf, powf, with logf under powf) as one portable
 * C implementation (polynomials after Cephes, IEEE single operations only), linked into BOTH
 * the target and the host single-precision builds of the harness so that the two give the
 * same bits: each platform's own libm (newlib, glibc) rounds these
 * functions differently in the last place. The build maps the core's calls onto these by
 * compiling it with -include fw_math.h -DFW_MATH_RENAME (benchmarks/firmware.py, libm "fw"):
 * <math.h> is read first, untouched, and the names are redirected after it; sqrtf, fabsf and
 * copysignf stay the compiler's (correctly rounded / exact everywhere). fmodf is exact by
 * definition (the same bits in every libm): fw_fmodf is here for size only (newlib's fmodf, its
 * errno wrapper and the C library's reentrancy data are 0.56 KB of the image; fw_fmodf 0.2 KB).
 * Accuracy: about 1-2 ulp for the arguments the core gives (|x| < 1e4 rad); tanf is sinf/cosf
 * (2-3 ulp, the chain calls it once, at init); powf of a whole exponent (the chain's: dt^3,
 * dt^4, dt^5 in KF2) by repeated squaring, a few ulp; of any other exponent exp(y log x).
 */
#ifndef FW_MATH_H
#define FW_MATH_H

float fw_sinf(float x);
float fw_cosf(float x);
float fw_atan2f(float y, float x);
float fw_asinf(float x);
float fw_hypotf(float x, float y);
float fw_tanf(float x);
float fw_expf(float x);
float fw_logf(float x);
float fw_powf(float x, float y);
float fw_fmodf(float x, float y);

#ifdef FW_MATH_RENAME
#include <math.h>
#define sinf fw_sinf
#define cosf fw_cosf
#define atan2f fw_atan2f
#define asinf fw_asinf
#define hypotf fw_hypotf
#define tanf fw_tanf
#define expf fw_expf
#define logf fw_logf
#define powf fw_powf
#define fmodf fw_fmodf
#endif

#endif /* FW_MATH_H */
