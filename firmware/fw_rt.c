/*
 * fw_rt.c: run-time support of the target harness (linked into the target images only).
 *
 * __aeabi_l2f, the Arm run-time ABI's int64 -> float conversion, through the FPU: KF1 converts
 * its int64 counts to float in two places, and libgcc's conversion brings its whole software
 * single-precision add/subtract with it (540 bytes) on a part whose FPU adds in hardware. The
 * result is the correctly rounded one (round to nearest, ties to even) like libgcc's and the
 * host's: a value that fits 31 bits is converted by vcvt; a larger one is shifted down to 31
 * bits with the shifted-out bits kept as a sticky lowest bit (which rounds as they would) and
 * scaled back by a power of two (exact). The run-time ABI's helpers take and return in core
 * registers (the base procedure call standard) under the hard-float ABI too: pcs("aapcs").
 */
#include <stdint.h>

#if defined(__arm__) && defined(__ARM_PCS_VFP)
#define FW_RTABI __attribute__((pcs("aapcs")))
#else
#define FW_RTABI
#endif

FW_RTABI float __aeabi_l2f(int64_t v);

FW_RTABI float __aeabi_l2f(int64_t v) {
    uint64_t u = v < 0 ? 0u - (uint64_t)v : (uint64_t)v;
    uint32_t sticky = 0u;
    float r, scale = 1.0f;
    while (u >> 31) {
        sticky |= (uint32_t)u & 1u;
        u >>= 1;
        scale *= 2.0f;
    }
    r = (float)(int32_t)((uint32_t)u | sticky) * scale;
    return v < 0 ? -r : r;
}
