/* fw_math.c: see fw_math.h. Compile with -ffp-contract=off (no fused multiply-add). */
#include "fw_math.h"

#define FW_PIO2 1.5707963267948966f
#define FW_PIO4 0.7853981633974483f
#define FW_PI 3.1415926535897932f

static float fw_fabs(float x) { return x < 0.0f ? -x : x; }
static int fw_finite(float x) { return x == x && x - x == 0.0f; }
static float fw_sqrt(float x) { return __builtin_sqrtf(x); }

/* x reduced to [-pi/4, pi/4] by Cody-Waite (three parts of pi/4); the octant in *oct */
static float reduce(float x, int *oct) {
    int j = (int)(x * 1.27323954473516f); /* 4/pi */
    float y;
    if (j & 1) ++j;
    y = (float)j;
    *oct = j & 7;
    return ((x - y * 0.78515625f) - y * 2.4187564849853515625e-4f) - y * 3.77489497744594108e-8f;
}

static float sin_poly(float x) {
    float z = x * x;
    return ((-1.9515295891e-4f * z + 8.3321608736e-3f) * z - 1.6666654611e-1f) * z * x + x;
}

static float cos_poly(float x) {
    float z = x * x;
    return ((2.443315711809948e-5f * z - 1.388731625493765e-3f) * z + 4.166664568298827e-2f) * z * z -
           0.5f * z + 1.0f;
}

float fw_sinf(float x) {
    float sign = 1.0f, r;
    int oct;
    if (!fw_finite(x)) return x - x;
    if (x < 0.0f) {
        x = -x;
        sign = -1.0f;
    }
    r = reduce(x, &oct);
    if (oct > 3) {
        sign = -sign;
        oct -= 4;
    }
    return sign * ((oct == 1 || oct == 2) ? cos_poly(r) : sin_poly(r));
}

float fw_cosf(float x) {
    float sign = 1.0f, r;
    int oct;
    if (!fw_finite(x)) return x - x;
    x = fw_fabs(x);
    r = reduce(x, &oct);
    if (oct > 3) {
        sign = -sign;
        oct -= 4;
    }
    if (oct > 1) sign = -sign;
    return sign * ((oct == 1 || oct == 2) ? sin_poly(r) : cos_poly(r));
}

/* atan of x >= 0 */
static float atan_pos(float x) {
    float y0 = 0.0f, z;
    if (x > 2.414213562373095f) { /* tan(3 pi / 8) */
        y0 = FW_PIO2;
        x = -1.0f / x;
    } else if (x > 0.4142135623730950f) { /* tan(pi / 8) */
        y0 = FW_PIO4;
        x = (x - 1.0f) / (x + 1.0f);
    }
    z = x * x;
    return y0 + ((((8.05374449538e-2f * z - 1.38776856032e-1f) * z + 1.99777106478e-1f) * z -
                  3.33329491539e-1f) * z * x + x);
}

float fw_atan2f(float y, float x) {
    float a;
    if (x != x || y != y) return x + y;
    if (x == 0.0f) {
        if (y == 0.0f) return (__builtin_signbit(x) ? (__builtin_signbit(y) ? -FW_PI : FW_PI) : y);
        return y > 0.0f ? FW_PIO2 : -FW_PIO2;
    }
    a = atan_pos(fw_fabs(y / x)); /* |y/x| may be inf: atan_pos(inf) = pi/2 */
    if (x < 0.0f) a = FW_PI - a;
    return (y < 0.0f || (y == 0.0f && __builtin_signbit(y))) ? -a : a;
}

float fw_asinf(float x) {
    float a = fw_fabs(x), z, r;
    int big = 0;
    if (!(a <= 1.0f)) return (x - x) / (x - x); /* NaN */
    if (a > 0.5f) {
        z = 0.5f * (1.0f - a);
        r = fw_sqrt(z);
        big = 1;
    } else {
        r = a;
        z = a * a;
    }
    if (a >= 1e-4f || big)
        r = ((((4.2163199048e-2f * z + 2.4181311049e-2f) * z + 4.5470025998e-2f) * z + 7.4953002686e-2f) * z +
             1.6666752422e-1f) * z * r + r;
    if (big) r = FW_PIO2 - (r + r);
    return x < 0.0f ? -r : r;
}

float fw_hypotf(float x, float y) {
    float a = fw_fabs(x), b = fw_fabs(y), t;
    if (!fw_finite(a) || !fw_finite(b)) return (a != a) ? a : (b != b) ? b : a + b; /* inf wins */
    if (a < b) {
        t = a;
        a = b;
        b = t;
    }
    if (a == 0.0f) return 0.0f;
    t = b / a;
    return a * fw_sqrt(1.0f + t * t);
}

float fw_tanf(float x) { return fw_sinf(x) / fw_cosf(x); }

/* the bits of a float */
typedef union {
    float f;
    unsigned int u;
} fw_bits;

/* 2^n for -126 <= n <= 127 */
static float pow2i(int n) {
    fw_bits b;
    b.u = (unsigned int)(n + 127) << 23;
    return b.f;
}

/* Cephes expf: x = n ln2 + r (ln2 in two parts), a degree-6 polynomial of r, times 2^n */
float fw_expf(float x) {
    float t, z;
    int n;
    if (x != x) return x;
    if (x > 88.72283905206835f) return 1.0f / 0.0f;
    if (x < -103.972084f) return 0.0f;
    t = 1.44269504088896341f * x + 0.5f; /* floor(x log2(e) + 1/2) */
    n = (int)t;
    if ((float)n > t) --n;
    t = (float)n;
    x = (x - t * 0.693359375f) - t * -2.12194440e-4f;
    z = x * x;
    z = (((((1.9875691500e-4f * x + 1.3981999507e-3f) * x + 8.3334519073e-3f) * x + 4.1665795894e-2f) * x +
          1.6666665459e-1f) * x + 5.0000001201e-1f) * z + x + 1.0f;
    if (n > 127) return (z * 2.0f) * pow2i(n - 1);
    if (n < -126) return (z * pow2i(n + 64)) * 5.42101086242752217e-20f; /* 2^-64 */
    return z * pow2i(n);
}

/* Cephes logf: x = m 2^e, m in [sqrt(1/2), sqrt(2)), a degree-9 polynomial of m - 1 */
float fw_logf(float x) {
    fw_bits b;
    float y, z, fe;
    int e;
    if (x != x) return x;
    if (x < 0.0f) return (x - x) / (x - x);
    if (x == 0.0f) return -1.0f / 0.0f;
    if (!fw_finite(x)) return x;
    e = 0;
    if (x < 1.17549435e-38f) { /* subnormal: scale by 2^25 */
        x *= 33554432.0f;
        e = -25;
    }
    b.f = x;
    e += (int)((b.u >> 23) & 0xFFu) - 126; /* x = m 2^e, m in [0.5, 1) */
    b.u = (b.u & 0x807FFFFFu) | 0x3F000000u;
    x = b.f;
    if (x < 0.707106781186547524f) {
        --e;
        x = x + x - 1.0f;
    } else {
        x = x - 1.0f;
    }
    z = x * x;
    y = ((((((((7.0376836292e-2f * x - 1.1514610310e-1f) * x + 1.1676998740e-1f) * x - 1.2420140846e-1f) * x +
             1.4249322787e-1f) * x - 1.6668057665e-1f) * x + 2.0000714765e-1f) * x - 2.4999993993e-1f) * x +
         3.3333331174e-1f) * x * z;
    fe = (float)e;
    y += -2.12194440e-4f * fe;
    y += -0.5f * z;
    z = x + y;
    return z + 0.693359375f * fe;
}

float fw_powf(float x, float y) {
    float r, b;
    unsigned long n;
    if (y == 0.0f) return 1.0f;
    if (x != x || y != y) return x + y;
    if (fw_fabs(y) < 16777216.0f && (float)(long)y == y) { /* a whole exponent: repeated squaring */
        n = (unsigned long)(y < 0.0f ? -(long)y : (long)y);
        r = 1.0f;
        b = x;
        while (n) {
            if (n & 1u) r *= b;
            n >>= 1;
            if (n) b *= b;
        }
        return y < 0.0f ? 1.0f / r : r;
    }
    if (x < 0.0f) return (x - x) / (x - x); /* a negative base to a fractional power */
    if (x == 0.0f) return y > 0.0f ? 0.0f : 1.0f / 0.0f;
    return fw_expf(y * fw_logf(x));
}

/* x - n y with n = trunc(x / y), exactly (fmod has one right answer, so this is newlib's and
 * glibc's bits): the significands' long division on integers, after musl's fmodf. */
float fw_fmodf(float x, float y) {
    fw_bits bx, by;
    unsigned int ux, uy, sx, i;
    int ex, ey;
    bx.f = x;
    by.f = y;
    sx = bx.u & 0x80000000u;
    ux = bx.u & 0x7FFFFFFFu;
    uy = by.u & 0x7FFFFFFFu;
    if (uy == 0u || uy > 0x7F800000u || ux >= 0x7F800000u) return (x * y) / (x * y); /* y 0 or NaN, x inf or NaN */
    if (ux <= uy) return ux == uy ? 0.0f * x : x;                                   /* |x| <= |y| (y inf too) */
    ex = (int)(ux >> 23);
    ey = (int)(uy >> 23);
    /* the significands with their leading one, subnormals normalised */
    if (ex == 0) {
        for (i = ux << 9; !(i >> 31); i <<= 1) --ex;
        ux <<= 1 - ex;
    } else {
        ux = (ux & 0x007FFFFFu) | 0x00800000u;
    }
    if (ey == 0) {
        for (i = uy << 9; !(i >> 31); i <<= 1) --ey;
        uy <<= 1 - ey;
    } else {
        uy = (uy & 0x007FFFFFu) | 0x00800000u;
    }
    for (; ex > ey; --ex) {
        if (ux >= uy) {
            ux -= uy;
            if (ux == 0u) return 0.0f * x;
        }
        ux <<= 1;
    }
    if (ux >= uy) {
        ux -= uy;
        if (ux == 0u) return 0.0f * x;
    }
    for (; !(ux >> 23); ux <<= 1) --ex;
    if (ex > 0)
        ux = (ux - 0x00800000u) | ((unsigned int)ex << 23);
    else
        ux >>= 1 - ex; /* subnormal: exact (the remainder is below |y|, no bits are lost) */
    bx.u = ux | sx;
    return bx.f;
}
