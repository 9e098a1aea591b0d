/*
 * startup_m4.c: reset and vector table of the bare-metal harness on a Cortex-M4F (QEMU
 * mps2-an386): enable the FPU, copy .data, clear .bss, run main, end through semihosting.
 */
#include <stdint.h>

#include "io.h"

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;
int main(void);

void Reset_Handler(void);
static void Fault_Handler(void);

__attribute__((section(".vectors"), used)) static void (*const vectors[16])(void) = {
    (void (*)(void))(&_estack), Reset_Handler, Fault_Handler, Fault_Handler, Fault_Handler, Fault_Handler,
    Fault_Handler, 0, 0, 0, 0, Fault_Handler, Fault_Handler, 0, Fault_Handler, Fault_Handler};

void Reset_Handler(void) {
    uint32_t *src = &_sidata, *dst;
    /* CP10 and CP11 full access: the FPU (before any floating-point instruction) */
    *(volatile uint32_t *)0xE000ED88u |= 0xFu << 20;
    __asm__ volatile("dsb\n\tisb" ::: "memory");
    for (dst = &_sdata; dst < &_edata;) *dst++ = *src++;
    for (dst = &_sbss; dst < &_ebss;) *dst++ = 0u;
    io_exit(main());
}

static void Fault_Handler(void) {
    io_puts("firmware: fault");
    io_exit(3);
}
