/*
 * driver.h: the one interface between the firmware harness (main.c) and the compiled stage it
 * runs. The harness knows nothing of the stage: it reads a configuration block and rows of
 * inputs, calls fw_step per row and writes the output rows. driver_chain.c runs the whole
 * chain (nb_chain), driver_kf1.c KF1 alone: one switch of the build script
 * (benchmarks/firmware.py --driver chain|kf1).
 *
 * Reals are nb_real (float in the firmware build, -DNB_SINGLE; double in the host reference
 * build), time stamps nb_stamp (double). See firmware/README.md for the file formats.
 */
#ifndef FW_DRIVER_H
#define FW_DRIVER_H

#include "nb_real.h"

#define FW_MAX_CFG 80 /* configuration values (double) */
#define FW_MAX_IN 32  /* inputs per row (nb_real) */
#define FW_MAX_OUT 32 /* outputs per row (nb_real) */

extern const char fw_name[];   /* the stage, for the report */
extern const int fw_n_cfg;     /* configuration values the driver expects */
extern const int fw_n_in;      /* inputs per row */
extern const int fw_n_out;     /* outputs per row */
extern const unsigned fw_state_bytes; /* sizeof the stage's state (its whole RAM outside the stack) */

/* Start the stage from the configuration block (cfg[0 .. fw_n_cfg-1]). 0 when it is usable. */
int fw_init(const double cfg[]);

/* One row: time t (s), in[0 .. fw_n_in-1] -> out[0 .. fw_n_out-1]. */
void fw_step(nb_stamp t, const nb_real in[], nb_real out[]);

#endif /* FW_DRIVER_H */
