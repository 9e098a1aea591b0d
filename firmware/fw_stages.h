/*
 * fw_stages.h: the per-stage timing of the firmware's -DFW_STAGES build (target only).
 *
 * benchmarks/firmware.py force-includes this header into nb_chain.c (-include fw_stages.h) for
 * that build, so nb_chain_step's NB_STAGE_MARK(k) hooks read SysTick between the stages; in
 * every other build the hooks vanish (nb_chain.c defines them as nothing). driver_chain.c owns
 * the counters, clears them before each step and hands them out as FW_NSTAGE more out columns.
 */
#ifndef FW_STAGES_H
#define FW_STAGES_H

#include <stdint.h>

#ifndef FW_TARGET
#error "FW_STAGES reads the target's SysTick"
#endif

#define FW_NSTAGE 11
#define FW_SYST_CVR (*(volatile uint32_t *)0xE000E018u)

extern uint32_t fw_stage_ticks[FW_NSTAGE]; /* the ticks of each stage in this step */
extern uint32_t fw_stage_prev;             /* SysTick at the last mark */

/* the ticks since the last mark into stage k (SysTick counts down, 24 bits) */
#define NB_STAGE_MARK(k)                                                       \
    do {                                                                       \
        uint32_t now_;                                                         \
        __asm__ volatile("" ::: "memory");                                     \
        now_ = FW_SYST_CVR;                                                    \
        fw_stage_ticks[k] += (fw_stage_prev - now_) & 0xFFFFFFu;               \
        fw_stage_prev = now_;                                                  \
        __asm__ volatile("" ::: "memory");                                     \
    } while (0)

#endif
