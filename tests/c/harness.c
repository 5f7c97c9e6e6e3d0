/* The test harness of the C export (tests/test_c_export.py): replays recorded trials.
 *
 * harness INPUTS OUTPUTS COPY_AT STATE
 * INPUTS (doubles): the number of trials, then per trial its ticks, q0 (n), dq0 (n) and per
 * tick q (n), dq (n), f_ext (m), x_r (m). OUTPUTS (doubles): per tick tau (n) and the tau of
 * a copy of the state's bytes taken before global tick COPY_AT (zeros before it); per trial
 * psi (r) and T_e (the state's double 9, -1 before); last, for each refused step (a step
 * before ilc_start, then at COPY_AT q NaN, dq inf, x_r NaN) its return code and 1 if the
 * state's bytes were unchanged. STATE: the state's bytes at the end. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "ilc_controller.h"

#define N ILC_NQ
#define M ILC_TASK_DIM

static double *read_all(const char *path, long *count) {
    FILE *file = fopen(path, "rb");
    double *data;
    long size;
    if (!file) return NULL;
    fseek(file, 0, SEEK_END);
    size = ftell(file);
    fseek(file, 0, SEEK_SET);
    data = malloc(size);
    *count = size / (long)sizeof(double);
    if (fread(data, sizeof(double), *count, file) != (size_t)*count) return NULL;
    fclose(file);
    return data;
}

/* one step with a bad input (which: 0 q, 1 dq, 2 x_r): its code, and the state unchanged */
static void refuse(void *state, void *before, const double *tick, int which, double *result) {
    double bad[N > M ? N : M], tau[N];
    const double *q = tick, *dq = tick + N, *f = tick + 2 * N, *x_r = tick + 2 * N + M;
    memcpy(before, state, ilc_state_size());
    memcpy(bad, which == 2 ? x_r : which == 1 ? dq : q, sizeof(double) * (which == 2 ? M : N));
    bad[0] = which == 1 ? INFINITY : NAN;
    result[0] = which == 0   ? ilc_step(state, bad, dq, f, x_r, tau)
                : which == 1 ? ilc_step(state, q, bad, f, x_r, tau)
                             : ilc_step(state, q, dq, f, bad, tau);
    result[1] = memcmp(before, state, ilc_state_size()) == 0;
}

int main(int argc, char **argv) {
    int copied = 0, trial, which;
    long count, at = 1, k, global = 0, copy_at;
    double *in, *a, *b, *before, tau[N], tau_b[N], results[8] = {0};
    FILE *out, *last;
    if (argc != 5 || !(in = read_all(argv[1], &count))) return 2;
    copy_at = atol(argv[3]);
    a = malloc(ilc_state_size());
    b = malloc(ilc_state_size());
    before = malloc(ilc_state_size());
    out = fopen(argv[2], "wb");
    if (!a || !b || !before || !out || ilc_init(a) != 0) return 2;
    memcpy(before, a, ilc_state_size());
    results[0] = ilc_step(a, in, in, in, in, tau);
    results[1] = memcmp(before, a, ilc_state_size()) == 0;
    for (trial = 0; trial < (int)in[0]; ++trial) {
        long ticks = (long)in[at];
        if (ilc_start(a, in + at + 1, in + at + 1 + N) != 0) return 3;
        if (copied && ilc_start(b, in + at + 1, in + at + 1 + N) != 0) return 3;
        for (k = 0, at += 1 + 2 * N; k < ticks; ++k, ++global, at += 2 * N + 2 * M) {
            const double *t = in + at;
            if (global == copy_at) {
                for (which = 0; which < 3; ++which) refuse(a, before, t, which, results + 2 + 2 * which);
                memcpy(b, a, ilc_state_size());
                copied = 1;
            }
            if (ilc_step(a, t, t + N, t + 2 * N, t + 2 * N + M, tau) != 0) return 4;
            memset(tau_b, 0, sizeof tau_b);
            if (copied && ilc_step(b, t, t + N, t + 2 * N, t + 2 * N + M, tau_b) != 0) return 4;
            fwrite(tau, sizeof(double), N, out);
            fwrite(tau_b, sizeof(double), N, out);
        }
        fwrite(ilc_psi(a), sizeof(double), ILC_N_BASE, out);
        fwrite(a + 9, sizeof(double), 1, out);
    }
    fwrite(results, sizeof(double), 8, out);
    fclose(out);
    if (!(last = fopen(argv[4], "wb"))) return 2;
    fwrite(a, 1, ilc_state_size(), last);
    fclose(last);
    return 0;
}
