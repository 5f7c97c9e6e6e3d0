"""The C of the export's excitation window: the blocks, the check at each one, the freeze at T_e.

Part of the glue of :mod:`ilc_pin.control.c_glue` (its ``$window``), in the
same plain C99: eq. (31)'s check as a Cholesky factor of ``Q − λ̄ I``
(upper, as LAPACK's ``dpotrf``), eq. (32)'s freeze with the eigen-factors of
the implicit step of
:meth:`~ilc_pin.control.excitation.CompositeLearning.implicit_factors` by a
cyclic Jacobi in ``long double``, and the window of
:class:`~ilc_pin.control.excitation.ExcitationWindow` as a ring of blocks.
"""

from __future__ import annotations

WINDOW = r"""
/* lambda_min(Q) >= threshold: Q - threshold I has a Cholesky factor (upper, as LAPACK) */
static int excited(const double *Q, double *U) {
    int i, j, k;
    for (j = 0; j < RB; ++j) {
        double d = Q[j + j * RB] - THRESHOLD;
        for (k = 0; k < j; ++k) d -= U[k + j * RB] * U[k + j * RB];
        if (!(d > 0.0)) return 0;
        d = sqrt(d);
        U[j + j * RB] = d;
        for (i = j + 1; i < RB; ++i) {
            double a = Q[j + i * RB];
            for (k = 0; k < j; ++k) a -= U[k + j * RB] * U[k + i * RB];
            U[j + i * RB] = a / d;
        }
    }
    return 1;
}

/* the eigenvalues lam and eigenvectors V (columns) of the symmetric A (destroyed): cyclic
 * Jacobi in long double, so that the factors are as accurate as LAPACK's in double */
static void eigen(long double *A, long double *V, long double *lam) {
    int i, j, p, q, sweep;
    for (i = 0; i < RB; ++i) {
        for (j = 0; j < RB; ++j) V[i + j * RB] = i == j ? 1.0L : 0.0L;
    }
    for (sweep = 0; sweep < 100; ++sweep) {
        long double off = 0.0L, scale = 0.0L;
        for (p = 0; p < RB; ++p) {
            scale += A[p + p * RB] * A[p + p * RB];
            for (q = p + 1; q < RB; ++q) off += A[p + q * RB] * A[p + q * RB];
        }
        if (!(off > 1e-44L * scale)) break; /* off-diagonal below 1e-22 of the diagonal */
        for (p = 0; p < RB - 1; ++p) {
            for (q = p + 1; q < RB; ++q) {
                long double apq = A[p + q * RB], theta, t, c, s;
                if (apq == 0.0L) continue;
                theta = (A[q + q * RB] - A[p + p * RB]) / (2.0L * apq);
                t = (theta >= 0.0L ? 1.0L : -1.0L) / (fabsl(theta) + sqrtl(theta * theta + 1.0L));
                c = 1.0L / sqrtl(t * t + 1.0L);
                s = t * c;
                for (i = 0; i < RB; ++i) { /* A <- A G: columns p and q */
                    long double aip = A[i + p * RB], aiq = A[i + q * RB];
                    A[i + p * RB] = c * aip - s * aiq;
                    A[i + q * RB] = s * aip + c * aiq;
                }
                for (i = 0; i < RB; ++i) { /* A <- G^T A: rows p and q */
                    long double api = A[p + i * RB], aqi = A[q + i * RB];
                    A[p + i * RB] = c * api - s * aqi;
                    A[q + i * RB] = s * api + c * aqi;
                }
                A[p + q * RB] = A[q + p * RB] = 0.0L;
                for (i = 0; i < RB; ++i) { /* V <- V G */
                    long double vip = V[i + p * RB], viq = V[i + q * RB];
                    V[i + p * RB] = c * vip - s * viq;
                    V[i + q * RB] = s * vip + c * viq;
                }
            }
        }
    }
    for (i = 0; i < RB; ++i) lam[i] = A[i + i * RB];
}

/* at T_e: the factors of the implicit step, (G^1/2 U, U^T G^-1/2, max(Lambda, 0), G r_e);
 * the one tick that uses 2 r^2 + r long doubles of stack (the rest of the export uses O(r)) */
static void freeze(double *z) {
    double *params = z + PARAMS;
    const double *Q = z + WIN_Q, *r_e = z + WIN_R;
    long double A[RB * RB], V[RB * RB], lam[RB];
    double gain[RB], root[RB];
    int i, j;
    for (i = 0; i < RB; ++i) {
        gain[i] = K2 * params[P_ADAPTATION + i];
        if (!(gain[i] > 0.0)) return; /* K2 = 0: no prediction-error term, the factors stay */
        root[i] = sqrt(gain[i]);
    }
    for (j = 0; j < RB; ++j) {
        for (i = 0; i < RB; ++i) {
            long double sym = 0.5L * ((long double)Q[i + j * RB] + Q[j + i * RB]);
            A[i + j * RB] = root[i] * sym * root[j];
        }
    }
    eigen(A, V, lam);
    for (j = 0; j < RB; ++j) {
        for (i = 0; i < RB; ++i) {
            params[P_IMPLICIT_LEFT + i + j * RB] = (double)(root[i] * V[i + j * RB]);
            params[P_IMPLICIT_RIGHT + i + j * RB] = (double)(V[j + i * RB] / root[j]);
        }
        params[P_IMPLICIT_LAMBDA + j] = lam[j] > 0.0L ? (double)lam[j] : 0.0;
        params[P_IMPLICIT_B + j] = gain[j] * r_e[j];
    }
}

/* the open block into the window; the oldest blocks out while the rest fill the window */
static void push(double *z) {
    double *ring = z + RING, *entry;
    int i, head = (int)z[H_WIN_HEAD], blocks = (int)z[H_WIN_BLOCKS];
    entry = ring + ((head + blocks) % RING_CAPACITY) * RING_ENTRY;
    for (i = 0; i < RB * RB + RB; ++i) {
        z[WIN_Q + i] += z[BLOCK_Q + i];
        entry[i] = z[BLOCK_Q + i];
        z[BLOCK_Q + i] = 0.0;
    }
    entry[RB * RB + RB] = z[H_BLOCK_COUNT];
    z[H_WIN_COUNT] += z[H_BLOCK_COUNT];
    z[H_BLOCK_COUNT] = 0.0;
    blocks += 1;
    for (;;) {
        const double *old = ring + head * RING_ENTRY;
        if (z[H_WIN_COUNT] - old[RB * RB + RB] < WINDOW_SAMPLES) break;
        for (i = 0; i < RB * RB + RB; ++i) z[WIN_Q + i] -= old[i];
        z[H_WIN_COUNT] -= old[RB * RB + RB];
        head = (head + 1) % RING_CAPACITY;
        blocks -= 1;
    }
    z[H_WIN_HEAD] = head;
    z[H_WIN_BLOCKS] = blocks;
}

/* the excitation check at t (eq. 31) and, the first time it passes, the freeze (eq. 32) */
static void check(double *z, double t) {
    z[H_NEXT_CHECK] += CHECK_PERIOD;
    if (z[H_NEXT_CHECK] <= t) z[H_NEXT_CHECK] = t + CHECK_PERIOD;
    if (z[H_BLOCK_COUNT] > 0.0) {
        int i, j;
        for (j = 0; j < RB; ++j) { /* the block's lower triangle from its upper one */
            for (i = j + 1; i < RB; ++i) z[BLOCK_Q + i + j * RB] = z[BLOCK_Q + j + i * RB];
        }
        push(z);
    }
    if (!excited(z + WIN_Q, z + SCRATCH)) return;
    freeze(z);
    z[H_T_E] = t;
    z[H_REGRESSION] = 0.0;
}

/* the window sample sqrt(dt) [W row by row, y] (eq. 33) into the open block: A^T A (its upper
 * triangle, mirrored at the check) and A^T y, a row of A at a time */
static void add_sample(double *z, const double *sample) {
    double *Q = z + BLOCK_Q, *r = z + BLOCK_R;
    const double *y = sample + NQ * RB;
    int i, j, k;
    for (k = 0; k < NQ; ++k) {
        const double *a = sample + k * RB;
        for (j = 0; j < RB; ++j) {
            double *column = Q + j * RB;
            const double aj = a[j];
            for (i = 0; i <= j; ++i) column[i] += a[i] * aj;
            r[j] += aj * y[k];
        }
    }
    z[H_BLOCK_COUNT] += 1.0;
}
"""
"""The window's functions, substituted into the glue's source."""
