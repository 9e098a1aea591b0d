/*
 * driver_kf1.c: KF1 (nb_kf1, the attitude EKF) behind the harness's driver interface.
 *
 * cfg: field_ned_ut[3], gravity_ms2 (the reference field and gravity; default settings).
 * in:  gyr[3] rad/s, acc[3] m/s^2, mag[3] uT (NaN: no reading), gap, mag_trusted, reopen (0/1).
 * out: status (NB_KF1_*), aligned (0/1), q[4] (tool to NED), P[0][0], P[1][1], P[2][2] (rad^2);
 *      q and P are NaN while not aligned.
 */
#include <stddef.h>

#include "driver.h"
#include "nb_kf1.h"

const char fw_name[] = "kf1";
const int fw_n_cfg = 4;
const int fw_n_in = 12;
const int fw_n_out = 9;
const unsigned fw_state_bytes = (unsigned)sizeof(nb_kf1_state);

static nb_kf1_state kf1; /* the harness's one instance (a firmware has it statically) */

int fw_init(const double cfg[]) {
    nb_real f[3];
    int i;
    for (i = 0; i < 3; ++i) f[i] = NB_RD(cfg[i]);
    nb_kf1_init(&kf1, NULL, f, NB_RD(cfg[3]));
    return 0;
}

void fw_step(nb_stamp t, const nb_real in[], nb_real out[]) {
    int i, have;
    if (in[11] != NB_R(0.0)) nb_kf1_reopen(&kf1);
    have = nb_kf1_update(&kf1, nb_time_of(t), in, in + 3, in + 6, NULL, in[9] != NB_R(0.0), in[10] != NB_R(0.0));
    out[0] = (nb_real)nb_kf1_status(&kf1);
    out[1] = (nb_real)have;
    for (i = 0; i < 4; ++i) out[2 + i] = have ? kf1.q[i] : NB_NAN;
    for (i = 0; i < 3; ++i) out[6 + i] = have ? kf1.P[i][i] : NB_NAN;
}
