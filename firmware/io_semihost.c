/*
 * io_semihost.c: the harness's file access on an Arm Cortex-M through semihosting (BKPT 0xAB;
 * QEMU with -semihosting-config enable=on,target=native, or a debug probe). No C library.
 */
#include <stdint.h>

#include "io.h"

enum { SYS_OPEN = 0x01, SYS_CLOSE = 0x02, SYS_WRITE0 = 0x04, SYS_WRITE = 0x05, SYS_READ = 0x06,
       SYS_EXIT = 0x18 };

static uintptr_t semihost(uintptr_t op, const void *arg) {
    register uintptr_t r0 __asm__("r0") = op;
    register uintptr_t r1 __asm__("r1") = (uintptr_t)arg;
    __asm__ volatile("bkpt 0xab" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

static size_t length(const char *s) {
    size_t n = 0;
    while (s[n]) ++n;
    return n;
}

int io_open(const char *path, int write) {
    uintptr_t a[3];
    a[0] = (uintptr_t)path;
    a[1] = write ? 5u : 1u; /* "wb" : "rb" */
    a[2] = length(path);
    return (int)(intptr_t)semihost(SYS_OPEN, a);
}

size_t io_read(int h, void *buf, size_t n) {
    uintptr_t a[3];
    a[0] = (uintptr_t)h;
    a[1] = (uintptr_t)buf;
    a[2] = n;
    return n - semihost(SYS_READ, a); /* the call returns the bytes NOT read */
}

size_t io_write(int h, const void *buf, size_t n) {
    uintptr_t a[3];
    a[0] = (uintptr_t)h;
    a[1] = (uintptr_t)buf;
    a[2] = n;
    return n - semihost(SYS_WRITE, a); /* the bytes NOT written */
}

void io_close(int h) {
    uintptr_t a[1];
    a[0] = (uintptr_t)h;
    semihost(SYS_CLOSE, a);
}

void io_puts(const char *s) {
    semihost(SYS_WRITE0, s);
    semihost(SYS_WRITE0, "\n");
}

void io_exit(int code) {
    /* AArch32: the reason itself in r1; QEMU exits 0 on ApplicationExit, 1 on any other */
    semihost(SYS_EXIT, (const void *)(uintptr_t)(code == 0 ? 0x20026u : 0x20023u));
    for (;;) {
    }
}
