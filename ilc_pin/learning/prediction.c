/* Predicted trials: the target impedance (eq. 6) integrated by RK4 for a
 * batch of references, in the learned environment of
 * ilc_pin.learning.surrogate (a local linear fit to the nearest samples).
 *
 * The same arithmetic as ilc_pin.sim.ideal.integrate_ideal with one RK4 step
 * per sample and a LearnedEnvironment as the environment;
 * tests/test_prediction.py checks the two against each other.
 *
 * Nearest samples: a k-d tree, and for each trial a cache of the 2k samples
 * nearest to a recent query point c. A query q within delta of c has its k
 * nearest among them while r_k(c) + 2 delta < r_2k(c) (each of the k nearest
 * of q lies within r_k(c) + delta of q, so within r_k(c) + 2 delta of c), so
 * the cache answers exactly (kept strict, for ties); otherwise the tree answers and c becomes q.
 *
 * Arrays are C-ordered doubles:
 *   inverse_inertia, damping, stiffness   (P, m, m) F' = M_D^-1, C_D, G_D of each trial
 *   reference                             (2 steps + 1, P, m), x_r at every half step
 *   points, forces                        (S, d)   the samples (S = 0: free space)
 *   x, f                                  (steps + 1, P, m) outputs: position, force
 *   kept                                  (P,)     output: 1 if every sample of the trial
 *                                                  is finite with max_i |x_i| <= bound, else
 *                                                  0 (its integration stopped at the first
 *                                                  sample that is not; the rest is left as is)
 */
#include <math.h>
#include <stddef.h>
#include <stdlib.h>
#include <string.h>

#define MAX_TASK 6
#define MAX_POSITION 3
#define MAX_NEIGHBOURS 64
#define LEAF 8

typedef struct {
    int S, d, k, cached; /* cached: samples kept per trial, min(2k, S) */
    const double *points, *forces;
    double ridge, contact; /* the slopes are pulled towards -contact n n^T [N/m] */
    int *index;             /* the tree's permutation of the samples */
    int nodes;              /* nodes of the tree */
    int *lo, *hi, *axis;    /* node n holds index[lo[n] .. hi[n]) */
    double *split;
} Model;

typedef struct {
    double centre[MAX_POSITION];
    int valid;
    int index[2 * MAX_NEIGHBOURS];
    double r_k, r_cached; /* distances from the centre to its k-th and last cached sample */
    double last[MAX_POSITION]; /* the last query, */
    int near[MAX_NEIGHBOURS];  /* its k nearest, */
    double margin;             /* and how much nearer they are than any other sample */
} Cache;

static inline double distance2(const double *a, const double *b, int d) {
    double s = 0.0;
    for (int j = 0; j < d; ++j) s += (a[j] - b[j]) * (a[j] - b[j]);
    return s;
}

/* ---------------------------------------------------------------- k-d tree */

static void select_nth(Model *mo, int lo, int hi, int nth, int axis) {
    const int d = mo->d;
    while (hi - lo > 1) {
        const double pivot = mo->points[mo->index[(lo + hi) / 2] * d + axis];
        int i = lo, j = hi - 1;
        while (i <= j) {
            while (mo->points[mo->index[i] * d + axis] < pivot) ++i;
            while (mo->points[mo->index[j] * d + axis] > pivot) --j;
            if (i <= j) {
                const int t = mo->index[i];
                mo->index[i++] = mo->index[j];
                mo->index[j--] = t;
            }
        }
        if (nth <= j) hi = j + 1;
        else if (nth >= i) lo = i;
        else return;
    }
}

static int build(Model *mo, int lo, int hi) {
    const int n = mo->nodes++, d = mo->d;
    mo->lo[n] = lo;
    mo->hi[n] = hi;
    mo->axis[n] = -1;
    if (hi - lo <= LEAF) return n;
    int best = 0;
    double spread = -1.0;
    for (int j = 0; j < d; ++j) {
        double low = INFINITY, high = -INFINITY;
        for (int i = lo; i < hi; ++i) {
            const double v = mo->points[mo->index[i] * d + j];
            low = v < low ? v : low;
            high = v > high ? v : high;
        }
        if (high - low > spread) {
            spread = high - low;
            best = j;
        }
    }
    const int mid = (lo + hi) / 2;
    select_nth(mo, lo, hi, mid, best);
    mo->axis[n] = best;
    mo->split[n] = mo->points[mo->index[mid] * d + best];
    build(mo, lo, mid); /* child n + 1 */
    mo->lo[n] = build(mo, mid, hi); /* an inner node keeps its second child in lo */
    return n;
}

/* Insert (r2, i) into the sorted list of the count nearest, at most size long. */
static void insert(double *r2, int *id, int *count, int size, double value, int i) {
    int at;
    if (*count < size) {
        at = (*count)++;
    } else {
        if (value >= r2[size - 1]) return;
        at = size - 1;
    }
    while (at > 0 && r2[at - 1] > value) {
        r2[at] = r2[at - 1];
        id[at] = id[at - 1];
        --at;
    }
    r2[at] = value;
    id[at] = i;
}

static void search(const Model *mo, int n, const double *q, double *r2, int *id, int *count,
                   int size) {
    if (mo->axis[n] < 0) {
        for (int i = mo->hi[n] - 1; i >= mo->lo[n]; --i) {
            const int s = mo->index[i];
            const double v = distance2(q, mo->points + (size_t)s * mo->d, mo->d);
            if (*count < size || v < r2[size - 1]) insert(r2, id, count, size, v, s);
        }
        return;
    }
    const double gap = q[mo->axis[n]] - mo->split[n];
    const int near = gap < 0 ? n + 1 : mo->lo[n], far = gap < 0 ? mo->lo[n] : n + 1;
    search(mo, near, q, r2, id, count, size);
    if (*count < size || gap * gap < r2[size - 1]) search(mo, far, q, r2, id, count, size);
}

/* ------------------------------------------------------- local linear fit */

/* The force at q: an affine fit to the k nearest samples (ilc_pin.learning.
 * surrogate.local_linear_fit), its slopes pulled towards -K n n^T (n the
 * direction of the samples' weighted mean force), evaluated at q, each
 * component keeping the sign of that component over those samples (between
 * their extremes where they have both signs). Written once per dimension D
 * (the macro), so that the compiler unrolls the small loops. */
#define DEFINE_FIT(D)                                                                         \
    static void fit_##D(const Model *mo, const double *q, const int *id, const double *r2,   \
                        double reach2, double *f) {                                          \
        enum { B = D + 1 };                                                                   \
        double normal[B][B] = {{0}}, rhs[B][D] = {{0}};                                       \
        const double reach = fmax(sqrt(reach2), 1e-12);                                       \
        const double scale = 1.0 / (1.0001 * reach * 1.0001 * reach);                         \
        double total = 0.0, low[D], high[D], mean[D] = {0}; /* extremes, weighted sum */     \
        for (int j = 0; j < D; ++j) {                                                         \
            low[j] = INFINITY;                                                                \
            high[j] = -INFINITY;                                                              \
        }                                                                                     \
        for (int n = 0; n < mo->k; ++n) {                                                     \
            const double ratio2 = r2[n] * scale; /* (distance / (1.0001 reach))^2 */          \
            const double w = (1.0 - ratio2) * (1.0 - ratio2) + 1e-6;                          \
            const double *point = mo->points + (size_t)id[n] * D;                             \
            const double *force = mo->forces + (size_t)id[n] * D;                             \
            for (int j = 0; j < D; ++j) { /* ternaries: fmin and fmax are calls */            \
                low[j] = force[j] < low[j] ? force[j] : low[j];                               \
                high[j] = force[j] > high[j] ? force[j] : high[j];                            \
                mean[j] += w * force[j];                                                      \
            }                                                                                 \
            double basis[B];                                                                  \
            basis[0] = 1.0;                                                                   \
            for (int j = 0; j < D; ++j) basis[1 + j] = point[j] - q[j];                       \
            for (int i = 0; i < B; ++i) {                                                     \
                const double wb = w * basis[i];                                               \
                for (int j = i; j < B; ++j) normal[i][j] += wb * basis[j];                    \
                for (int j = 0; j < D; ++j) rhs[i][j] += wb * force[j];                       \
            }                                                                                 \
            total += w;                                                                       \
        }                                                                                     \
        for (int i = 0; i < B; ++i)                                                           \
            for (int j = 0; j < i; ++j) normal[i][j] = normal[j][i];                          \
        const double lambda = mo->ridge * total * reach * reach;                              \
        for (int i = 1; i < B; ++i) normal[i][i] += lambda;                                   \
        double size2 = 0.0;                                                                   \
        for (int j = 0; j < D; ++j) size2 += mean[j] * mean[j];                               \
        if (size2 > 0.0) { /* the contact's slopes -K n n^T, symmetric */                      \
            const double pull = -lambda * mo->contact / size2;                                \
            for (int i = 0; i < D; ++i)                                                       \
                for (int j = 0; j < D; ++j) rhs[1 + i][j] += pull * mean[i] * mean[j];        \
        }                                                                                     \
        /* Gaussian elimination with partial pivoting; row 0 of the solution is the force */ \
        for (int c = 0; c < B; ++c) {                                                         \
            int pivot = c;                                                                    \
            for (int r = c + 1; r < B; ++r)                                                   \
                if (fabs(normal[r][c]) > fabs(normal[pivot][c])) pivot = r;                   \
            if (pivot != c) {                                                                 \
                for (int j = 0; j < B; ++j) {                                                 \
                    const double t = normal[c][j];                                            \
                    normal[c][j] = normal[pivot][j];                                          \
                    normal[pivot][j] = t;                                                     \
                }                                                                             \
                for (int j = 0; j < D; ++j) {                                                 \
                    const double t = rhs[c][j];                                               \
                    rhs[c][j] = rhs[pivot][j];                                                \
                    rhs[pivot][j] = t;                                                        \
                }                                                                             \
            }                                                                                 \
            for (int r = c + 1; r < B; ++r) {                                                 \
                const double factor = normal[r][c] / normal[c][c];                            \
                for (int j = c; j < B; ++j) normal[r][j] -= factor * normal[c][j];            \
                for (int j = 0; j < D; ++j) rhs[r][j] -= factor * rhs[c][j];                  \
            }                                                                                 \
        }                                                                                     \
        for (int r = B - 1; r >= 0; --r)                                                      \
            for (int j = 0; j < D; ++j) {                                                     \
                double s = rhs[r][j];                                                         \
                for (int c = r + 1; c < B; ++c) s -= normal[r][c] * rhs[c][j];                \
                rhs[r][j] = s / normal[r][r];                                                 \
            }                                                                                 \
        for (int j = 0; j < D; ++j) { /* the sign of the samples, or between their extremes */ \
            const double lo = low[j] >= 0.0 ? 0.0 : high[j] > 0.0 ? low[j] : -INFINITY;       \
            const double hi = high[j] <= 0.0 ? 0.0 : low[j] < 0.0 ? high[j] : INFINITY;       \
            f[j] = rhs[0][j] < lo ? lo : rhs[0][j] > hi ? hi : rhs[0][j];                     \
        }                                                                                     \
    }
DEFINE_FIT(1)
DEFINE_FIT(2)
DEFINE_FIT(3)

static void fit(const Model *mo, const double *q, const int *id, const double *r2, double reach2,
                double *f) {
    if (mo->d == 1) fit_1(mo, q, id, r2, reach2, f);
    else if (mo->d == 2) fit_2(mo, q, id, r2, reach2, f);
    else fit_3(mo, q, id, r2, reach2, f);
}

/* Move the k smallest of r2[0..size) (with their ids) to the front, the k-th at k - 1. */
static void select_smallest(double *r2, int *id, int size, int k) {
    int lo = 0, hi = size;
    while (hi - lo > 1) {
        const double pivot = r2[(lo + hi) / 2];
        int i = lo, j = hi - 1;
        while (i <= j) {
            while (r2[i] < pivot) ++i;
            while (r2[j] > pivot) --j;
            if (i <= j) {
                const double t = r2[i];
                r2[i] = r2[j];
                r2[j] = t;
                const int u = id[i];
                id[i] = id[j];
                id[j] = u;
                ++i;
                --j;
            }
        }
        if (k - 1 <= j) hi = j + 1;
        else if (k - 1 >= i) lo = i;
        else return;
    }
}

/* The learned force at p: the k nearest of the last query when they are
 * still the k nearest, else from the trial's cache when it holds them, else
 * from the tree (which refills the cache around p).
 *
 * Moving by delta changes every distance by at most delta, so the last
 * query's k nearest stay the k nearest while 2 delta is less than their
 * margin: the distance of the nearest other sample (a cached one, or a
 * lower bound for every sample past the cache) less that of the k-th. The
 * RK4 stages of one step move far less than that, and reuse the set. */
static void learned_force(const Model *mo, Cache *cache, const double *p, double *f) {
    const int d = mo->d, k = mo->k, size = mo->cached;
    double r2[2 * MAX_NEIGHBOURS] = {0};
    int id[2 * MAX_NEIGHBOURS], count = 0;
    if (cache->valid && 4.0 * distance2(p, cache->last, d) < cache->margin * cache->margin) {
        double reach2 = 0.0;
        for (int n = 0; n < k; ++n) {
            id[n] = cache->near[n];
            r2[n] = distance2(p, mo->points + (size_t)id[n] * d, d);
            reach2 = r2[n] > reach2 ? r2[n] : reach2;
        }
        fit(mo, p, id, r2, reach2, f);
        return;
    }
    double delta = sqrt(distance2(p, cache->centre, d)); /* from the cache's centre */
    if (cache->valid && cache->r_k + 2.0 * delta < cache->r_cached) {
        for (int n = 0; n < size; ++n) {
            id[n] = cache->index[n];
            r2[n] = distance2(p, mo->points + (size_t)id[n] * d, d);
        }
        select_smallest(r2, id, size, k);
    } else {
        search(mo, 0, p, r2, id, &count, size);
        memcpy(cache->centre, p, sizeof(double) * d);
        memcpy(cache->index, id, sizeof(int) * size);
        cache->r_k = sqrt(r2[k - 1]);
        cache->r_cached = size == mo->S ? INFINITY : sqrt(r2[size - 1]);
        cache->valid = 1;
        delta = 0.0; /* p is the centre now */
    }
    double other2 = INFINITY; /* the nearest other cached sample, squared */
    for (int n = k; n < size; ++n) other2 = r2[n] < other2 ? r2[n] : other2;
    const double past = cache->r_cached - delta;
    const double other = sqrt(other2) < past ? sqrt(other2) : past;
    memcpy(cache->last, p, sizeof(double) * d);
    memcpy(cache->near, id, sizeof(int) * k);
    cache->margin = other - sqrt(r2[k - 1]);
    fit(mo, p, id, r2, r2[k - 1], f);
}

/* ------------------------------------------------------------ integration */

typedef struct {
    int m;
    const double *inverse_inertia, *damping, *stiffness;
    const Model *model;
    Cache *cache;
} Problem;

/* x'' of eq. (6): M_D x'' + C_D x' + G_D (x - x_r) = f, and the force f. */
static void acceleration(const Problem *pr, const double *x, const double *v, const double *x_r,
                         double *a, double *f) {
    const int m = pr->m;
    double residual[MAX_TASK];
    for (int i = 0; i < m; ++i) f[i] = 0.0;
    if (pr->model->S > 0) learned_force(pr->model, pr->cache, x, f);
    for (int i = 0; i < m; ++i) {
        double r = f[i];
        for (int j = 0; j < m; ++j)
            r -= pr->damping[i * m + j] * v[j] + pr->stiffness[i * m + j] * (x[j] - x_r[j]);
        residual[i] = r;
    }
    for (int i = 0; i < m; ++i) {
        double s = 0.0;
        for (int j = 0; j < m; ++j) s += pr->inverse_inertia[i * m + j] * residual[j];
        a[i] = s;
    }
}

/* Finite, with max_i |x_i| <= bound. */
static int inside(int m, const double *x, const double *v, double bound) {
    for (int i = 0; i < m; ++i)
        if (!isfinite(x[i]) || !isfinite(v[i]) || fabs(x[i]) > bound) return 0;
    return 1;
}

/* Returns 0, or -1 for sizes out of range, -2 when out of memory. */
/* Trials first .. last - 1 of the batch (callers may run disjoint ranges at once). */
int ilc_pin_predict(int P, int first, int last, int m, int steps, double h,
                    const double *inverse_inertia,
                    const double *damping, const double *stiffness, const double *reference,
                    int S, int d, const double *points, const double *forces, int k,
                    double ridge, double contact, double bound, double *x_out,
                    double *f_out, int *kept) {
    if (m < 1 || m > MAX_TASK || d < 1 || d > MAX_POSITION || d > m || S < 0) return -1;
    if (first < 0 || last > P || first > last) return -1;
    if (S > 0 && (k < 1 || k > MAX_NEIGHBOURS || k > S)) return -1;
    Model mo = {S, d, k, 2 * k < S ? 2 * k : S, points, forces, ridge, contact, NULL, 0,
                NULL, NULL, NULL, NULL};
    const int capacity = S + 2; /* leaves hold at least LEAF / 2 samples */
    mo.index = malloc(sizeof(int) * (S > 0 ? S : 1));
    mo.lo = malloc(sizeof(int) * capacity);
    mo.hi = malloc(sizeof(int) * capacity);
    mo.axis = malloc(sizeof(int) * capacity);
    mo.split = malloc(sizeof(double) * capacity);
    int status = 0;
    if (!mo.index || !mo.lo || !mo.hi || !mo.axis || !mo.split) {
        status = -2;
        goto done;
    }
    for (int s = 0; s < S; ++s) mo.index[s] = s;
    if (S > 0) build(&mo, 0, S);
    for (int p = first; p < last; ++p) {
        Cache cache = {{0}, 0, {0}, 0.0, 0.0, {0}, {0}, 0.0};
        const size_t own = (size_t)p * m * m; /* this trial's target impedance */
        const Problem pr = {m, inverse_inertia + own, damping + own, stiffness + own, &mo,
                            &cache};
        double x[MAX_TASK] = {0}, v[MAX_TASK] = {0};
        kept[p] = 1;
        for (int k_ = 0; k_ <= steps; ++k_) {
            double a1[MAX_TASK], a2[MAX_TASK], a3[MAX_TASK], a4[MAX_TASK], f[MAX_TASK];
            double x2[MAX_TASK], v2[MAX_TASK], x3[MAX_TASK], v3[MAX_TASK], x4[MAX_TASK],
                v4[MAX_TASK];
            const double *r0 = reference + ((size_t)(2 * k_) * P + p) * m;
            acceleration(&pr, x, v, r0, a1, f);
            for (int i = 0; i < m; ++i) {
                x_out[((size_t)k_ * P + p) * m + i] = x[i];
                f_out[((size_t)k_ * P + p) * m + i] = f[i];
            }
            if (!inside(m, x, v, bound)) {
                kept[p] = 0;
                break;
            }
            if (k_ == steps) break;
            const double *r1 = r0 + (size_t)P * m, *r2 = r1 + (size_t)P * m;
            for (int i = 0; i < m; ++i) {
                x2[i] = x[i] + 0.5 * h * v[i];
                v2[i] = v[i] + 0.5 * h * a1[i];
            }
            acceleration(&pr, x2, v2, r1, a2, f);
            for (int i = 0; i < m; ++i) {
                x3[i] = x[i] + 0.5 * h * v2[i];
                v3[i] = v[i] + 0.5 * h * a2[i];
            }
            acceleration(&pr, x3, v3, r1, a3, f);
            for (int i = 0; i < m; ++i) {
                x4[i] = x[i] + h * v3[i];
                v4[i] = v[i] + h * a3[i];
            }
            acceleration(&pr, x4, v4, r2, a4, f);
            for (int i = 0; i < m; ++i) {
                x[i] += h / 6 * (v[i] + 2 * v2[i] + 2 * v3[i] + v4[i]);
                v[i] += h / 6 * (a1[i] + 2 * a2[i] + 2 * a3[i] + a4[i]);
            }
        }
    }
done:
    free(mo.index);
    free(mo.lo);
    free(mo.hi);
    free(mo.axis);
    free(mo.split);
    return status;
}
