"""The hand-written C of the export (:mod:`ilc_pin.control.c_export`): the glue around the updates.

The excitation window's C (the check, the freeze, the blocks) is in
:mod:`ilc_pin.control.c_window`. Plain C99 with no heap, no globals that
change and no library but ``libm``: the caller's state buffer holds
everything, so several controllers may run side by side and a state may be
copied byte for byte. The text is
a ``string.Template``: its ``$``-names are filled in by the exporter.
"""

from __future__ import annotations

from string import Template

HEADER = Template(
    r"""/* ilc_controller.h: the adaptive impedance controller of scenario $scenario, exported by
 * ilc-pin $version. Plain C99; no heap; the caller owns the state (see README.md). */
#ifndef ILC_CONTROLLER_H
#define ILC_CONTROLLER_H

#include <stddef.h>

#ifdef __cplusplus
extern "C" {
#endif

#define ILC_NQ $n                 /* joints */
#define ILC_TASK_DIM $m           /* task coordinates */
#define ILC_N_BASE $r             /* base parameters of the estimate psi */
#define ILC_RATE $rate          /* control rate [Hz]; every step is 1 / ILC_RATE s */

#define ILC_OK 0
#define ILC_NOT_FINITE 1          /* q, dq or x_r not finite: the state is unchanged */
#define ILC_NOT_STARTED 2         /* ilc_step before ilc_start: the state is unchanged */
#define ILC_NOT_INITIALISED 3     /* ilc_start on bytes ilc_init did not write: unchanged */
#define ILC_NULL 4                /* a NULL state, q, dq, x_r or tau: nothing is written */

size_t ilc_state_size(void);
int ilc_init(void *state);
int ilc_start(void *state, const double *q, const double *dq);
int ilc_step(void *state, const double *q, const double *dq,
             const double *f_ext, const double *x_r, double *tau);
int ilc_nq(void);
int ilc_task_dim(void);
const double *ilc_psi(const void *state);

#ifdef __cplusplus
}
#endif

#endif
"""
)

SOURCE = Template(
    r"""/* ilc_controller.c: the glue of the exported controller (scenario $scenario, ilc-pin
 * $version): the two state slots, the excitation window, the check and the freeze. The law of
 * one tick is in the generated files ilc_update_*.c; the layout of the state is in README.md. */
#include "ilc_controller.h"

#include <float.h>
#include <math.h>
#include <string.h>

int ilc_update_lean(const double **arg, double **res, int *iw, double *w, int mem);
int ilc_update_regression(const double **arg, double **res, int *iw, double *w, int mem);
int ilc_start_terms(const double **arg, double **res, int *iw, double *w, int mem);

#define NQ ILC_NQ
#define MT ILC_TASK_DIM
#define RB ILC_N_BASE
$defines
/* the parts of the state buffer, in doubles from its start */
#define H_SLOT 0          /* which slot holds the state of the last tick (0 or 1) */
#define H_TICKS 1         /* ticks since ilc_start */
#define H_REGRESSION 2    /* 1 before T_e: the regression filters and the window run */
#define H_STARTED 3       /* INITIALISED after ilc_init, STARTED once ilc_start ran */
#define H_NEXT_CHECK 4    /* time of the next excitation check [s] */
#define H_BLOCK_COUNT 5   /* window samples in the open block */
#define H_WIN_HEAD 6      /* ring index of the oldest block of the window */
#define H_WIN_BLOCKS 7    /* blocks in the window */
#define H_WIN_COUNT 8     /* window samples in the window */
#define H_T_E 9           /* trial time at which excitation was reached [s], -1 before */
#define HEADER_SIZE 10
/* what H_STARTED holds: values no zeroed or stray bytes hold, so that a state ilc_init did not
 * write is refused instead of stepped into a NaN torque */
#define INITIALISED 1437013.0
#define STARTED 2874026.0
#define SLOT0 HEADER_SIZE
#define SLOT1 (SLOT0 + STATE_FULL)
#define PARAMS (SLOT1 + STATE_FULL)
#define BLOCK_Q (PARAMS + PARAM_SIZE)
#define BLOCK_R (BLOCK_Q + RB * RB)
#define WIN_Q (BLOCK_R + RB)
#define WIN_R (WIN_Q + RB * RB)
#define RING (WIN_R + RB)
#define RING_ENTRY (RB * RB + RB + 1) /* a block: its Q (r x r), its r and its count */
#define SCRATCH (RING + RING_CAPACITY * RING_ENTRY)
#define SCRATCH_SIZE (RB * RB + NQ * RB + 2 * NQ + RECORD_SIZE + WORK_SIZE)
#define STATE_DOUBLES (SCRATCH + SCRATCH_SIZE)
#define WORK (STATE_DOUBLES - WORK_SIZE) /* the work of the generated functions */

static const double EXPORTED_PARAMS[PARAM_SIZE] = {
$params
};
static const double EXPORTED_PSI[RB] = {
$psi
};

size_t ilc_state_size(void) { return sizeof(double) * STATE_DOUBLES; }
int ilc_nq(void) { return NQ; }
int ilc_task_dim(void) { return MT; }

static int finite(const double *v, int k) {
    int i;
    for (i = 0; i < k; ++i) {
        if (!(fabs(v[i]) <= DBL_MAX)) return 0;
    }
    return 1;
}

static double *slot(double *z, int p) { return z + (p ? SLOT1 : SLOT0); }

int ilc_init(void *state) {
    double *z = (double *)state;
    if (!z) return ILC_NULL;
    memset(z, 0, sizeof(double) * STATE_DOUBLES);
    memcpy(z + PARAMS, EXPORTED_PARAMS, sizeof EXPORTED_PARAMS);
    memcpy(z + SLOT0 + S_PSI, EXPORTED_PSI, sizeof EXPORTED_PSI);
    z[H_REGRESSION] = EXPORTED_REGRESSION;
    z[H_T_E] = EXPORTED_T_E;
    z[H_STARTED] = INITIALISED;
    return ILC_OK;
}

int ilc_start(void *state, const double *q, const double *dq) {
    double *z = (double *)state, *params = z + PARAMS, *s0 = z + SLOT0, *scratch = z + SCRATCH;
    double psi[RB];
    const double *arg[3];
    double *res[3];
    int iw[1];
    if (!z || !q || !dq) return ILC_NULL;
    if (z[H_STARTED] != INITIALISED && z[H_STARTED] != STARTED) return ILC_NOT_INITIALISED;
    if (!finite(q, NQ) || !finite(dq, NQ)) return ILC_NOT_FINITE;
    memcpy(psi, slot(z, (int)z[H_SLOT]) + S_PSI, sizeof psi); /* the estimate carries over */
    arg[0] = q; arg[1] = dq; arg[2] = params;
    res[0] = s0 + S_X_A; res[1] = s0 + S_X_A_INPUT; res[2] = scratch;
    memset(s0, 0, sizeof(double) * STATE_FULL);
    memset(z + BLOCK_Q, 0, sizeof(double) * (RING - BLOCK_Q));
    ilc_start_terms(arg, res, iw, z + WORK, 0); /* J dq + Xi x, Omega x_a, Y_p(q, dq) */
    memcpy(params + P_Y_P0, scratch, sizeof(double) * NQ * RB);
    memcpy(s0 + S_PSI, psi, sizeof psi);
    memcpy(s0 + S_Q_LAST, q, sizeof(double) * NQ);
    memcpy(s0 + S_DQ_LAST, dq, sizeof(double) * NQ);
    memcpy(params + P_Q_REST, q, sizeof(double) * NQ);
    params[P_T0] = 0.0;
    z[H_SLOT] = 0.0;
    z[H_TICKS] = 0.0;
    z[H_REGRESSION] = z[H_T_E] < 0.0 ? 1.0 : 0.0;
    z[H_STARTED] = STARTED;
    z[H_NEXT_CHECK] = CHECK_PERIOD;
    z[H_BLOCK_COUNT] = z[H_WIN_HEAD] = z[H_WIN_BLOCKS] = z[H_WIN_COUNT] = 0.0;
    return ILC_OK;
}

$window
int ilc_step(void *state, const double *q, const double *dq,
             const double *f_ext, const double *x_r, double *tau) {
    double *z = (double *)state, *scratch, *command, *sample, *record, *work;
    double t, period, ok, ticks;
    const double *arg[8];
    double *res[5];
    int iw[1], p, regression;
    if (!z || !q || !dq || !x_r || !tau) return ILC_NULL;
    if (z[H_STARTED] != STARTED) return ILC_NOT_STARTED;
    scratch = z + SCRATCH;
    command = scratch + RB * RB;
    sample = command + NQ;
    record = sample + NQ * RB + NQ;
    work = z + WORK;
    p = (int)z[H_SLOT];
    regression = z[H_REGRESSION] != 0.0;
    ticks = z[H_TICKS];
    if (!finite(q, NQ) || !finite(dq, NQ) || !finite(x_r, MT)) return ILC_NOT_FINITE;
    period = ticks > 0.0 ? DT : 0.0; /* the first tick propagates nothing */
    t = ticks * DT;
    static const double no_force[MT] = {0.0};
    arg[0] = &t; arg[1] = &period; arg[2] = q; arg[3] = dq; arg[4] = f_ext ? f_ext : no_force;
    arg[5] = x_r;
    arg[6] = slot(z, p); arg[7] = z + PARAMS;
    res[0] = slot(z, 1 - p); res[1] = command; res[2] = record; res[3] = &ok; res[4] = sample;
    (regression ? ilc_update_regression : ilc_update_lean)(arg, res, iw, work, 0);
    memcpy(tau, command, sizeof(double) * NQ);
    z[H_SLOT] = 1 - p;
    z[H_TICKS] = ticks + 1.0;
    if (regression && period > 0.0) {
        add_sample(z, sample);
        if (t >= z[H_NEXT_CHECK] - TIME_TOLERANCE) check(z, t);
    }
    return ILC_OK;
}

const double *ilc_psi(const void *state) {
    const double *z = (const double *)state;
    if (!z || (z[H_STARTED] != INITIALISED && z[H_STARTED] != STARTED)) return NULL;
    return z + (z[H_SLOT] != 0.0 ? SLOT1 : SLOT0) + S_PSI;
}
"""
)

PRAGMAS = (
    "/* ilc-pin: CasADi's generated code takes work arguments a function may not use */\n"
    "#if defined(__GNUC__)\n"
    '#pragma GCC diagnostic ignored "-Wunused-parameter"\n'
    "#endif\n"
)
"""Put before a generated file: the one warning of CasADi's output that cannot be avoided."""
