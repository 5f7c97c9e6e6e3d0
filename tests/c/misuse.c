/* Misuse of the C export's API (tests/test_c_export.py): each case's return code, on one line.
 *
 * misuse Q0...: q0 (ILC_NQ joint positions); prints, space-separated: ilc_step and ilc_start on
 * zeroed bytes, ilc_step and ilc_start on stray bytes (0xff; ilc_start's code plus 10 if
 * ilc_psi then gives NULL), ilc_init(NULL), ilc_start with a
 * NULL q, ilc_step with a NULL state, q, dq, x_r and tau, ilc_psi(NULL) == NULL (1), then the
 * step with a NULL f_ext and whether its torque is the step's with a zero force (1). */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "ilc_controller.h"

#define N ILC_NQ
#define M ILC_TASK_DIM

int main(int argc, char **argv) {
    double q[N], dq[N] = {0}, f[M] = {0}, x_r[M] = {0}, tau[N], tau0[N];
    void *z = malloc(ilc_state_size()), *y = malloc(ilc_state_size());
    int i;
    if (argc != N + 1 || !z || !y) return 2;
    for (i = 0; i < N; ++i) q[i] = atof(argv[i + 1]);
    memset(z, 0, ilc_state_size());
    i = ilc_step(z, q, dq, f, x_r, tau);
    printf("%d %d ", i, ilc_start(z, q, dq));
    memset(z, 0xff, ilc_state_size());
    i = ilc_step(z, q, dq, f, x_r, tau);
    printf("%d %d ", i, ilc_start(z, q, dq) + 10 * (ilc_psi(z) == NULL));
    printf("%d ", ilc_init(NULL));
    if (ilc_init(z) != 0) return 3;
    printf("%d ", ilc_start(z, NULL, dq));
    if (ilc_start(z, q, dq) != 0) return 4;
    printf("%d %d %d %d %d ", ilc_step(NULL, q, dq, f, x_r, tau), ilc_step(z, NULL, dq, f, x_r, tau),
           ilc_step(z, q, NULL, f, x_r, tau), ilc_step(z, q, dq, f, NULL, tau),
           ilc_step(z, q, dq, f, x_r, NULL));
    printf("%d ", ilc_psi(NULL) == NULL);
    memcpy(y, z, ilc_state_size());
    if (ilc_step(y, q, dq, f, x_r, tau0) != 0) return 5;
    i = ilc_step(z, q, dq, NULL, x_r, tau); /* then the comparison: arguments are unordered */
    printf("%d %d\n", i, memcmp(tau, tau0, sizeof tau) == 0);
    return 0;
}
