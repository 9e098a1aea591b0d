/*
 * main.c: the firmware harness. Reads a recorded stream (in.bin), runs the stage behind
 * driver.h on every row and writes the output rows (out.bin); on the target (FW_TARGET) it
 * also measures, per row, the instructions of fw_step (SysTick around the call, QEMU run with
 * -icount shift=0 so that virtual time counts instructions; the tick-to-instruction ratio is
 * calibrated on a loop of known length) into steps.bin, and the stack high-water mark (the
 * stack region painted before the run and scanned after) into stats.bin.
 * The same file builds for the host (io_host.c): the rows must be the target's bit for bit.
 * File formats: firmware/README.md.
 */
#include <stdint.h>

#include "driver.h"
#include "io.h"

#define CHUNK 64 /* rows per file read */
#define ROW_MAX (8 + FW_MAX_IN * 8)

static unsigned char inbuf[CHUNK * ROW_MAX];
static unsigned char outbuf[CHUNK * FW_MAX_OUT * 8];
static uint32_t stepbuf[CHUNK];

static void copy(void *dst, const void *src, unsigned n) {
    unsigned char *d = (unsigned char *)dst;
    const unsigned char *s = (const unsigned char *)src;
    while (n--) *d++ = *s++;
}

static int same(const char *a, const char *b, unsigned n) {
    while (n--)
        if (*a++ != *b++) return 0;
    return 1;
}

static int fail(const char *why) {
    io_puts(why);
    return 2;
}

/* ---------------------------------------------------------------- the statistics */
/* stats.bin: u32 n, then n u32 values in the order of STAT_KEYS in benchmarks/firmware.py
 * (rows, real_bytes, state_bytes; on the target also calib_insns, calib_ticks, ticks_total,
 * ticks_max, row_max, stack_at_main, stack_io, stack_loop, stack_region) */
#define N_STATS 12
static uint32_t fw_stats[1 + N_STATS];

/* ---------------------------------------------------------------- target measurements */
#ifdef FW_TARGET
#define SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t *)0xE000E018u)
#define PAINT 0xA5C3A5C3u
extern uint32_t _sstack, _estack;

static void timer_start(void) {
    SYST_RVR = 0xFFFFFFu;
    SYST_CVR = 0u;
    SYST_CSR = 5u; /* enabled, processor clock, no interrupt */
}
static uint32_t timer_now(void) { return SYST_CVR; }
static uint32_t ticks(uint32_t t0, uint32_t t1) { return (t0 - t1) & 0xFFFFFFu; } /* counts down */

static uintptr_t sp_now(void) {
    uintptr_t sp;
    __asm__ volatile("mov %0, sp" : "=r"(sp));
    return sp;
}

/* paint the free stack below this function's frame */
static __attribute__((noinline)) void paint(void) {
    uint32_t *p = &_sstack, *top = (uint32_t *)(sp_now() - 64u);
    while (p < top) *p++ = PAINT;
}

/* the deepest word written since paint(): bytes of stack used, from the top */
static __attribute__((noinline)) uint32_t high_water(void) {
    const uint32_t *p = &_sstack;
    while (p < &_estack && *p == PAINT) ++p;
    return (uint32_t)((uintptr_t)&_estack - (uintptr_t)p);
}

/* a loop of exactly 2 x n instructions (subs, bne) */
static __attribute__((noinline)) void spin(uint32_t n) {
    __asm__ volatile("1: subs %0, %0, #1\n\tbne 1b" : "+r"(n) : : "cc");
}
#endif

int main(void) {
    char magic[8];
    uint32_t hdr[4], ohdr[4], n_rows, row_bytes, k, done;
    static double cfg[FW_MAX_CFG];
    int fin, fout, fsteps = -1, fstat;
    uint32_t total = 0; /* ticks of all rows (the statistics are 32-bit) */
    uint32_t worst = 0, worst_row = 0;
#ifdef FW_TARGET
    uint32_t calib_ticks, stack_io, stack_loop, sp_main, t0, t1;
    timer_start();
    t0 = timer_now();
    spin(1000000u);
    t1 = timer_now();
    calib_ticks = ticks(t0, t1);
#endif
    fin = io_open("in.bin", 0);
    if (fin < 0) return fail("fw: no in.bin");
    if (io_read(fin, magic, 8) != 8 || !same(magic, "NBFWIN1", 8) || io_read(fin, hdr, 16) != 16)
        return fail("fw: in.bin: not NBFWIN1");
    /* hdr: real_size, n_cfg, n_in, n_rows */
    if (hdr[0] != sizeof(nb_real)) return fail("fw: in.bin: not nb_real");
    if ((int)hdr[1] != fw_n_cfg || (int)hdr[2] != fw_n_in) return fail("fw: in.bin: not this driver's");
    n_rows = hdr[3];
    if (io_read(fin, cfg, 8u * hdr[1]) != 8u * hdr[1]) return fail("fw: in.bin: short");
    if (fw_init(cfg) != 0) return fail("fw: cfg refused");
    fout = io_open("out.bin", 1);
    if (fout < 0) return fail("fw: cannot write out.bin");
    ohdr[0] = sizeof(nb_real);
    ohdr[1] = (uint32_t)fw_n_out;
    ohdr[2] = n_rows;
    ohdr[3] = 0;
    io_write(fout, "NBFWOUT1", 8);
    io_write(fout, ohdr, 16);
    row_bytes = 8u + (uint32_t)fw_n_in * (uint32_t)sizeof(nb_real);
#ifdef FW_TARGET
    fsteps = io_open("steps.bin", 1);
    if (fsteps < 0) return fail("fw: cannot write steps.bin");
    sp_main = (uint32_t)((uintptr_t)&_estack - sp_now());
    /* the stack of the file calls alone, then of the whole loop */
    paint();
    io_write(fsteps, "", 0);
    stack_io = high_water();
    paint();
#endif
    for (done = 0; done < n_rows;) {
        uint32_t m = n_rows - done < CHUNK ? n_rows - done : CHUNK;
        if (io_read(fin, inbuf, m * row_bytes) != m * row_bytes) return fail("fw: in.bin: short");
        for (k = 0; k < m; ++k) {
            nb_stamp t;
            nb_real in[FW_MAX_IN], out[FW_MAX_OUT];
            uint32_t dt = 0;
            copy(&t, inbuf + k * row_bytes, 8);
            copy(in, inbuf + k * row_bytes + 8, (unsigned)fw_n_in * (unsigned)sizeof(nb_real));
#ifdef FW_TARGET
            t0 = timer_now();
            fw_step(t, in, out);
            t1 = timer_now();
            dt = ticks(t0, t1);
#else
            fw_step(t, in, out);
#endif
            stepbuf[k] = dt;
            total += dt;
            if (dt > worst) {
                worst = dt;
                worst_row = done + k;
            }
            copy(outbuf + k * (unsigned)fw_n_out * sizeof(nb_real), out, (unsigned)fw_n_out * (unsigned)sizeof(nb_real));
        }
        io_write(fout, outbuf, m * (uint32_t)fw_n_out * (uint32_t)sizeof(nb_real));
        if (fsteps >= 0) io_write(fsteps, stepbuf, m * 4u);
        done += m;
    }
    io_close(fin);
    io_close(fout);
    if (fsteps >= 0) io_close(fsteps);
    fw_stats[1] = n_rows;
    fw_stats[2] = sizeof(nb_real);
    fw_stats[3] = (uint32_t)fw_state_bytes;
    fw_stats[0] = 3;
#ifdef FW_TARGET
    stack_loop = high_water();
    fw_stats[4] = 2000000u;
    fw_stats[5] = calib_ticks;
    fw_stats[6] = total;
    fw_stats[7] = worst;
    fw_stats[8] = worst_row;
    fw_stats[9] = sp_main;
    fw_stats[10] = stack_io;
    fw_stats[11] = stack_loop;
    fw_stats[12] = (uint32_t)((uintptr_t)&_estack - (uintptr_t)&_sstack);
    fw_stats[0] = N_STATS;
#endif
    fstat = io_open("stats.bin", 1);
    if (fstat < 0) return fail("fw: cannot write stats.bin");
    io_write(fstat, fw_stats, 4u * (1u + fw_stats[0]));
    io_close(fstat);
    (void)worst_row;
    return 0;
}
