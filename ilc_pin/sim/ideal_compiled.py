"""The ideal plant compiled: eq. (6) by RK4 in C, for an environment with a CasADi form.

:func:`~ilc_pin.sim.ideal.integrate_ideal` steps eq. (6),
``M_D ẍ + C_D ẋ + G_D (x − x_r) = f_ext``, in NumPy: four RK4 stages per
step, each a handful of small array operations and one call of the
environment, about 0.5 ms per sample. Here the same step is one CasADi
``SX`` function, built from the same :func:`~ilc_pin.integrators.rk4_step`
and the environment's :meth:`~ilc_pin.environments.base.Environment.symbolic_force`,
and a small C driver generated beside it runs a whole trial: record the
sample, stop at the first state that is not finite or outside
``|x| ≤ bound`` (as the NumPy loop does), else take the sample's RK4 steps.

The library depends only on the environment's kind and the task's size
(its numbers, the impedance and the step are inputs), so one build serves
every stiffness, reference and impedance of a run, a sweep or a learner.
It is built once per cache and kept and trusted like every other library
(:mod:`ilc_pin.symbolic.cache`).
"""

from __future__ import annotations

import ctypes
import hashlib

import casadi as ca
import numpy as np

from ..control.impedance import TargetImpedance
from ..environments.base import Environment
from ..errors import BuildError
from ..integrators import rk4_step
from ..symbolic.cache import cache_folder, compile_library, default_cache_dir, load_or_compile

IDEAL_VERSION = "1"
"""Bumped whenever the generated step or its driver changes, so that caches are rebuilt."""

_DRIVER = """
/* ilc-pin: one ideal trial. table holds x_r at every half step (m per row); the
   record gets x, v, f at each sample; the return value is the samples recorded,
   or -1 if the step failed to evaluate. */
#include <math.h>
#include <stdlib.h>
#include <string.h>
long long ilc_pin_ideal_run(const double* table, long long steps, long long substeps,
                            const double* x0, const double* v0, const double* env,
                            const double* F, const double* C, const double* G, double h,
                            double bound, double* X, double* V, double* Fext) {{
    casadi_int sz_arg, sz_res, sz_iw, sz_w, k, i, j;
    casadi_int sa, sr, si, sw;
    ideal_step_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
    ideal_force_work(&sa, &sr, &si, &sw);
    if (sa > sz_arg) sz_arg = sa;
    if (sr > sz_res) sz_res = sr;
    if (si > sz_iw) sz_iw = si;
    if (sw > sz_w) sz_w = sw;
    casadi_int* iw = (casadi_int*) malloc(sizeof(casadi_int) * (sz_iw + 1));
    double* w = (double*) malloc(sizeof(double) * (sz_w + 4 * {m}));
    const double** arg = (const double**) malloc(sizeof(double*) * (sz_arg + 10));
    double** res = (double**) malloc(sizeof(double*) * (sz_res + 3));
    double* x = w + sz_w;
    double* v = x + {m};
    double* x_next = v + {m};
    double* v_next = x_next + {m};
    long long recorded = 0;
    int flag = 0;
    memcpy(x, x0, sizeof(double) * {m});
    memcpy(v, v0, sizeof(double) * {m});
    for (k = 0; k <= steps && !flag; ++k) {{
        int inside = 1;
        memcpy(X + k * {m}, x, sizeof(double) * {m});
        memcpy(V + k * {m}, v, sizeof(double) * {m});
        arg[0] = x; arg[1] = v; arg[2] = env;
        res[0] = Fext + k * {m};
        flag = ideal_force(arg, res, iw, w, 0);
        recorded = k + 1;
        for (j = 0; j < {m}; ++j) {{
            if (!isfinite(x[j]) || !isfinite(v[j]) || !(fabs(x[j]) <= bound)) inside = 0;
        }}
        if (k == steps || !inside) break;
        for (i = 0; i < substeps && !flag; ++i) {{
            const double* row = table + 2 * (k * substeps + i) * {m};
            arg[0] = x; arg[1] = v; arg[2] = row; arg[3] = row + {m}; arg[4] = row + 2 * {m};
            arg[5] = env; arg[6] = F; arg[7] = C; arg[8] = G; arg[9] = &h;
            res[0] = x_next; res[1] = v_next;
            flag = ideal_step(arg, res, iw, w, 0);
            memcpy(x, x_next, sizeof(double) * {m});
            memcpy(v, v_next, sizeof(double) * {m});
        }}
    }}
    free(iw);
    free(w);
    free(arg);
    free(res);
    return flag ? -1 : recorded;
}}
"""


def build_functions(environment: Environment, m: int) -> list[ca.Function]:
    """The RK4 step of eq. (6) and the environment's force, as CasADi functions.

    ``ideal_step(x, ẋ, x_r(t), x_r(t + h/2), x_r(t + h), env, F', C_D, G_D, h)``
    gives ``(x, ẋ)`` at ``t + h``; ``ideal_force(x, ẋ, env)`` gives ``f_ext``.
    ``F' = M_D⁻¹``; the matrices are column-major, as CasADi lays them out.
    """
    x, v = ca.SX.sym("x", m), ca.SX.sym("v", m)
    stages = [ca.SX.sym(f"x_r{k}", m) for k in range(3)]
    env = ca.SX.sym("env", environment.parameter_vector().size)
    F, C, G = (ca.SX.sym(k, m, m) for k in ("F", "C", "G"))
    h = ca.SX.sym("h")
    # rk4_step evaluates the acceleration at t, t + h/2 (twice) and t + h, in this order
    references = iter([stages[0], stages[1], stages[1], stages[2]])

    def accel(x_: ca.SX, v_: ca.SX, t_: ca.SX) -> ca.SX:
        x_r = next(references)
        f = environment.symbolic_force(x_, v_, env)
        return ca.mtimes(F, f - ca.mtimes(C, v_) - ca.mtimes(G, x_ - x_r))  # eq. (6) for ẍ

    x_next, v_next = rk4_step(accel, x, v, 0, h)
    step = ca.Function("ideal_step", [x, v, *stages, env, F, C, G, h], [x_next, v_next])
    force = ca.Function("ideal_force", [x, v, env], [environment.symbolic_force(x, v, env)])
    return [step, force]


class CompiledIdeal:
    """The compiled ideal trial of one environment kind and task size.

    Raises:
        BuildError: No C compiler, or the library could not be built or loaded.
    """

    def __init__(self, environment: Environment, m: int):
        key = f"{IDEAL_VERSION}|{environment.symbolic_key}|{m}"
        self.m = m
        name = "ideal_" + hashlib.sha256(key.encode()).hexdigest()[:16]
        folder = cache_folder("ideal-plant")
        driver = _DRIVER.format(m=m)

        def build() -> None:
            compile_library(build_functions(environment, m), folder, name, driver)

        library, _ = load_or_compile(
            folder / f"{name}.so", lambda copy: ctypes.CDLL(str(copy)), build
        )
        self._library = library  # kept: the function below lives in it
        doubles = np.ctypeslib.ndpointer(dtype=np.float64, flags="C_CONTIGUOUS")
        run = library.ilc_pin_ideal_run
        run.restype = ctypes.c_longlong
        run.argtypes = [
            doubles, ctypes.c_longlong, ctypes.c_longlong,  # table, steps, substeps
            doubles, doubles, doubles,  # x0, v0, the environment's numbers
            doubles, doubles, doubles, ctypes.c_double, ctypes.c_double,  # F', C_D, G_D, h, bound
            doubles, doubles, doubles,  # the record: x, v, f
        ]  # fmt: skip
        self._run = run

    def __call__(
        self,
        impedance: TargetImpedance,
        environment: Environment,
        table: np.ndarray,
        steps: int,
        substeps: int,
        x0: np.ndarray,
        v0: np.ndarray,
        h: float,
        bound: float,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(x, ẋ, f_ext)`` at the samples, up to the first one outside (that one included).

        Args:
            impedance: The target impedance (eq. 6).
            environment: The field; its numbers are read here.
            table: ``x_r`` at every half step, shape (2 · steps · substeps + 1, m).
            steps: Samples after the first.
            substeps: RK4 steps per sample.
            x0: Initial position, shape (m,).
            v0: Initial velocity, shape (m,).
            h: RK4 step [s].
            bound: The region ``max_i |x_i| ≤ bound`` the state may explore.
        """
        m = self.m
        X, V, Fext = (np.zeros((steps + 1, m)) for _ in range(3))
        matrices = (
            np.ascontiguousarray(A.T, dtype=float)  # column-major, as CasADi reads them
            for A in (impedance.F_prime, impedance.C_D, impedance.G_D)
        )
        recorded = self._run(
            np.ascontiguousarray(table, dtype=float), steps, substeps,
            np.ascontiguousarray(x0, dtype=float), np.ascontiguousarray(v0, dtype=float),
            np.ascontiguousarray(environment.parameter_vector(), dtype=float),
            *matrices, h, bound, X, V, Fext,
        )  # fmt: skip
        if recorded < 1:
            raise BuildError("the compiled ideal plant failed to evaluate")
        return X[:recorded], V[:recorded], Fext[:recorded]


def compiled_ideal(environment: Environment, m: int) -> CompiledIdeal | None:
    """The :class:`CompiledIdeal` for this kind of environment, built once per process and cache.

    None when the environment has no CasADi form, and after a build of its
    kind failed once (that call raised). The first environment of a kind
    builds it; later ones of the same kind only supply their numbers.

    Raises:
        BuildError: No C compiler, or the library could not be built or loaded.
    """
    if not environment.supports_symbolic:
        return None
    key = (environment.symbolic_key, m, str(default_cache_dir()))
    if key not in _BUILT:
        _BUILT[key] = None  # a failed build is not tried again in this process
        _BUILT[key] = CompiledIdeal(environment, m)
    return _BUILT[key]


_BUILT: dict[tuple[str, int, str], CompiledIdeal | None] = {}
