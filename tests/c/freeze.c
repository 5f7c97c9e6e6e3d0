/* The freeze of the C export on a given window (tests/test_c_export.py).
 *
 * freeze WINDOW_Q OFFSET STATE: a state started at q = dq = 0 and stepped once; then its
 * window's sum of W^T W (doubles from OFFSET, r x r) is read from WINDOW_Q, the next check is
 * made due, and one more step takes its sample, checks and, excited, freezes; the state's
 * bytes go to STATE. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "ilc_controller.h"

int main(int argc, char **argv) {
    double q[ILC_NQ] = {0}, f[ILC_TASK_DIM] = {0}, x_r[ILC_TASK_DIM] = {0}, tau[ILC_NQ];
    double *z = malloc(ilc_state_size());
    const long offset = argc == 4 ? atol(argv[2]) : 0;
    FILE *in, *out;
    if (argc != 4 || !z || ilc_init(z) || ilc_start(z, q, q) || ilc_step(z, q, q, f, x_r, tau))
        return 2;
    if (!(in = fopen(argv[1], "rb"))) return 2;
    if (fread(z + offset, sizeof(double), ILC_N_BASE * ILC_N_BASE, in) != ILC_N_BASE * ILC_N_BASE)
        return 2;
    fclose(in);
    z[4] = 0.0; /* the next check time: now */
    if (ilc_step(z, q, q, f, x_r, tau) || !(out = fopen(argv[3], "wb"))) return 3;
    fwrite(z, 1, ilc_state_size(), out);
    fclose(out);
    return 0;
}
