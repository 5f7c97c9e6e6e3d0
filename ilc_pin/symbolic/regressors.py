"""The regressors of an arm, built with CasADi over its parsed model tree and cached on disk.

Regressors (``n`` joints, ``p = 10 · n_bodies`` parameters), each the exact
Jacobian with respect to π of a torque of :class:`~ilc_pin.symbolic.spatial.SymbolicArm`:

* Slotine–Li ``Y(q, v, v_r, a_r)``, shape (n, p):
  ``Y π = M(q) a_r + C(q, v) v_r + G(q)``, with ``C`` the Christoffel
  matrix (``Ṁ − 2C`` skew; the one ``pin.computeCoriolisMatrix`` returns).
  ``C(q, v) w`` is symmetric bilinear in ``(v, w)`` and ``C(q, v) v`` is
  RNEA's velocity term ``h(q, v)``, so by polarisation
  ``C(q, v) w = ¼ [h(q, v + w) − h(q, v − w)]``;
* momentum ``Y_p(q, v)``: ``Y_p π = M(q) v``;
* filtered-regression bias ``Y_b(q, v)``: ``Y_b π = −C(q, v)ᵀ v + G(q)``,
  computed as ``−∂T/∂q + G`` since ``C(q, v)ᵀ v = ∂T/∂q`` for the kinetic
  energy ``T = ½ vᵀ M v`` (with ``p = M q̇`` and ``Ṁ = C + Cᵀ``:
  ``M q̈ + C q̇ + G = ṗ − Cᵀ q̇ + G``, which needs no acceleration; see
  docs/method.md §6);
* task space ``Y_x(q, v, a, b)`` for square ``J`` (paper Property 3, eq. 25):
  ``Y_x π = M_x a + C_x b + G_x = J⁻ᵀ Y(q, v, J⁻¹ b, J⁻¹(a − J̇ J⁻¹ b)) π``.

Base parameters: the columns of regressors stacked at random states are rank
deficient (not every inertial parameter is identifiable); a QR decomposition
with column pivoting (Gautier–Khalil) picks independent columns
``Y_b = Y[:, independent]`` and the map ``Ψ_b = B π`` with ``Y π = Y_b Ψ_b``
for every state.

Functions are built once per arm structure and cached (see
:mod:`ilc_pin.symbolic.cache`); with a C compiler present they are also
compiled to a shared library.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np
import pinocchio as pin

from ..errors import BuildError, IlcPinError, TaskError
from ..model.arm import Arm
from .cache import (
    building,
    built_file,
    cache_folder,
    load_compiled,
    load_function,
    load_or_build,
    load_trusted,
    save_function,
)
from .evaluate import Evaluator
from .spatial import SymbolicArm


@dataclass(frozen=True)
class BaseParameters:
    """Map from the full inertial parameters π to the base parameters Ψ_b (docs/method.md §7).

    Attributes:
        independent: Indices of π whose regressor columns form a basis, shape (r,).
        dependent: The other indices, shape (p − r,).
        beta: ``Ψ_b = π[independent] + beta @ π[dependent]``, shape (r, p − r).
        matrix: The same map as a matrix ``B``, ``Ψ_b = B π``, shape (r, p).
    """

    independent: np.ndarray
    dependent: np.ndarray
    beta: np.ndarray
    matrix: np.ndarray

    @property
    def count(self) -> int:
        """Number ``r`` of base parameters."""
        return len(self.independent)

    def project(self, pi: np.ndarray) -> np.ndarray:
        """Base parameters ``Ψ_b = B π``, shape (r,)."""
        return self.matrix @ np.asarray(pi, dtype=float)

    @classmethod
    def from_samples(cls, stacked: np.ndarray, rtol: float = 1e-8) -> BaseParameters:
        """Gautier–Khalil base parameters of a stacked regressor, shape (k, p).

        ``stacked`` is a regressor evaluated at many generic states; its
        numerical rank (pivoted QR, diagonal entries above ``rtol`` times the
        largest) is the number of base parameters.
        """
        import scipy.linalg  # only a first build needs it: 0.2 s of every process's start

        _, R, perm = scipy.linalg.qr(stacked, mode="economic", pivoting=True)
        diag = np.abs(np.diag(R))
        rank = int(np.sum(diag > rtol * diag[0]))
        independent, dependent = perm[:rank], perm[rank:]
        beta = scipy.linalg.solve_triangular(R[:rank, :rank], R[:rank, rank:])
        beta[np.abs(beta) < 1e-10] = 0.0
        p = stacked.shape[1]
        matrix = np.zeros((rank, p))
        matrix[:, independent] = np.eye(rank)
        matrix[:, dependent] = beta
        order = np.argsort(independent)  # keep base parameters in π's order
        return cls(independent[order], dependent, beta[order], matrix[order])


_FULL = ("slotine_li", "momentum", "filtered_bias")
_BASE_FIELDS = ("independent", "dependent", "beta", "matrix")
_KINEMATICS = ("task_position", "task_jacobian", "task_jacobian_dot")


def build_functions(
    arm_model: pin.Model, ee_frame_id: int, task: str, centre: np.ndarray | None = None
) -> dict[str, ca.Function]:
    """Build the CasADi functions of the regressors and task kinematics (no base ones).

    ``centre`` is the ``"pose"`` orientation chart's (see :class:`.SymbolicArm`).
    """
    sym = SymbolicArm(arm_model, ee_frame_id, task, centre)
    n = sym.n
    q, v, vr, ar = (ca.SX.sym(name, n) for name in ("q", "v", "vr", "ar"))
    zero = ca.SX.zeros(n)
    placements = sym.local_placements(q)
    tau_sl = (
        sym.rnea(placements, zero, ar, with_gravity=True)
        + 0.25 * sym.rnea(placements, v + vr, zero, with_gravity=False)
        - 0.25 * sym.rnea(placements, v - vr, zero, with_gravity=False)
    )
    tau_p = sym.rnea(placements, zero, v, with_gravity=False)
    T = sym.kinetic_energy(placements, v)
    tau_b = -ca.gradient(T, q) + sym.rnea(placements, zero, zero, with_gravity=True)
    x = sym.task_position(q)
    J = ca.jacobian(x, q)
    dJ = ca.reshape(ca.jtimes(ca.vec(J), q, v), J.shape[0], n)
    dense = ca.densify
    return {
        "slotine_li": ca.Function(
            "slotine_li",
            [q, v, vr, ar],
            [dense(ca.jacobian(tau_sl, sym.pi))],
            ["q", "v", "vr", "ar"],
            ["Y"],
        ),
        "momentum": ca.Function(
            "momentum", [q, v], [dense(ca.jacobian(tau_p, sym.pi))], ["q", "v"], ["Y_p"]
        ),
        "filtered_bias": ca.Function(
            "filtered_bias", [q, v], [dense(ca.jacobian(tau_b, sym.pi))], ["q", "v"], ["Y_b"]
        ),
        "task_position": ca.Function("task_position", [q], [x], ["q"], ["x"]),
        "task_jacobian": ca.Function("task_jacobian", [q], [dense(J)], ["q"], ["J"]),
        "task_jacobian_dot": ca.Function(
            "task_jacobian_dot", [q, v], [dense(dJ)], ["q", "v"], ["dJ"]
        ),
    }


def build_task_regressor(functions: dict[str, ca.Function], n: int, m: int) -> ca.Function:
    """``Y_x(q, v, a, b) = J⁻ᵀ Y(q, v, J⁻¹ b, J⁻¹(a − J̇ J⁻¹ b))`` for square ``J``.

    With ``v_r = J⁻¹ b`` and ``a_r = J⁻¹(a − J̇ v_r)``:
    ``J⁻ᵀ (M a_r + C v_r + G) = M_x a + C_x b + G_x`` (paper eq. 25).
    """
    q, v = ca.SX.sym("q", n), ca.SX.sym("v", n)
    a, b = ca.SX.sym("a", m), ca.SX.sym("b", m)
    J = functions["task_jacobian"](q)
    dJ = functions["task_jacobian_dot"](q, v)
    vr = ca.solve(J, b)
    ar = ca.solve(J, a - ca.mtimes(dJ, vr))
    Y = functions["slotine_li"](q, v, vr, ar)
    return ca.Function("task", [q, v, a, b], [ca.solve(J.T, Y)], ["q", "v", "a", "b"], ["Y_x"])


def base_functions(
    functions: dict[str, ca.Function], base: BaseParameters
) -> dict[str, ca.Function]:
    """Regressors in base coordinates: the independent columns of the full ones."""
    out = {}
    cols = [int(i) for i in base.independent]
    for name in _FULL:
        f = functions[name]
        args = [ca.SX.sym(f.name_in(i), f.size_in(i)) for i in range(f.n_in())]
        Y = f(*args)[:, cols]
        out[f"{name}_base"] = ca.Function(
            f"{name}_base", args, [Y], f.name_in(), [f"{f.name_out(0)}_base"]
        )
    return out


def sample_base_parameters(
    functions: dict[str, ca.Function],
    lower: np.ndarray,
    upper: np.ndarray,
    n_params: int,
    seed: int = 0,
) -> BaseParameters:
    """Base parameters from the Slotine–Li regressor at random generic states."""
    n = len(lower)
    rng = np.random.default_rng(seed)
    lo, hi = np.maximum(lower, -np.pi), np.minimum(upper, np.pi)
    count = max(20, int(np.ceil(3 * n_params / n)))
    rows = []
    f = functions["slotine_li"]
    for _ in range(count):
        q = rng.uniform(lo, hi)
        v, vr, ar = rng.normal(size=(3, n))
        rows.append(np.array(f(q, v, vr, ar)))
    return BaseParameters.from_samples(np.vstack(rows))


class Regressors:
    """CasADi-built regressors and task kinematics of one arm, callable with NumPy arrays.

    Build with :func:`regressors` (or :meth:`for_arm`). Each method returns a
    NumPy array; :meth:`function` gives the CasADi function itself, for
    composing larger symbolic expressions.

    Attributes:
        n: Number of joints.
        task_dim: Task dimension ``m``.
        n_params: Number of inertial parameters ``p = 10 · n_bodies``.
        base: The base-parameter map.
        backend: ``"compiled"`` or ``"vm"``, the one in use.
        seconds: Time it took to obtain the functions (build or load) [s].
        from_cache: True if nothing had to be built or compiled.
        folder: Cache folder of this model.
    """

    def __init__(
        self,
        functions: dict[str, ca.Function],
        symbolic: dict[str, ca.Function],
        base: BaseParameters,
        *,
        n: int,
        task_dim: int,
        backend: str,
        seconds: float,
        from_cache: bool,
        folder: Path,
    ):
        self._functions = functions
        self._symbolic = symbolic
        self.base = base
        self.n = n
        self.task_dim = task_dim
        self.n_params = int(base.matrix.shape[1])
        self.backend = backend
        self.seconds = seconds
        self.from_cache = from_cache
        self.folder = folder
        self._evaluators: dict[str, Evaluator] = {}

    @property
    def n_base(self) -> int:
        """Number of base parameters."""
        return self.base.count

    @classmethod
    def for_arm(
        cls, arm: Arm, backend: str = "auto", cache_dir: str | Path | None = None
    ) -> Regressors:
        """Load the regressors of ``arm`` from the cache, building them if needed.

        Args:
            arm: The arm.
            backend: ``"auto"``, ``"compiled"`` or ``"vm"``; ``"auto"`` compiles
                when a C compiler is found and falls back to the VM otherwise.
            cache_dir: Cache root (see :func:`~ilc_pin.symbolic.cache.default_cache_dir`).
        """
        if backend not in ("auto", "compiled", "vm"):
            raise IlcPinError(f"unknown backend {backend!r}; use 'auto', 'compiled' or 'vm'")
        folder = cache_folder(arm.model_hash(), cache_dir)
        start = time.perf_counter()
        built = False
        names = [*_FULL, *_KINEMATICS, *(f"{k}_base" for k in _FULL)]
        base_file = folder / "base.npz"
        try:
            loaded = {k: load_function(folder / f"{k}.casadi") for k in names}
            base = load_trusted(base_file, _load_base)
            if base is None or None in loaded.values():
                raise ValueError("not in the cache")
            functions = {k: f for k, f in loaded.items() if f is not None}
        except (OSError, KeyError, ValueError):
            with building(
                f"the regressors of {arm.name} ({arm.nv} joints) symbolically",
                folder,
                done="derived",
            ):
                functions = build_functions(
                    arm.model, arm.ee_frame_id, arm.task, arm.orientation_centre
                )
                base = sample_base_parameters(
                    functions, arm.lower_limit, arm.upper_limit, 10 * arm.n_bodies
                )
                functions.update(base_functions(functions, base))
            for k, f in functions.items():
                save_function(f, folder / f"{k}.casadi")
            with built_file(base_file) as tmp, open(tmp, "wb") as out:
                np.savez(out, **{k: getattr(base, k) for k in _BASE_FIELDS})
            built = True
        symbolic = dict(functions)
        used = "vm"
        if backend != "vm":
            try:
                functions, compiled_now = load_compiled(functions, folder, "regressors")
                built = built or compiled_now
                used = "compiled"
            except BuildError as e:
                if backend == "compiled":
                    raise
                warnings.warn(f"{e}; using CasADi's virtual machine", stacklevel=2)
        return cls(
            functions,
            symbolic,
            base,
            n=arm.nv,
            task_dim=arm.task_dim,
            backend=used,
            seconds=time.perf_counter() - start,
            from_cache=not built,
            folder=folder,
        )

    def function(self, name: str) -> ca.Function:
        """The CasADi function ``name`` (``"slotine_li"``, ``"momentum_base"``, ``"task"``...)."""
        if name == "task":
            return self._task_function()
        if name not in self._functions:
            raise IlcPinError(f"no function {name!r}; available: {', '.join(self._functions)}")
        return self._functions[name]

    def symbolic_function(self, name: str) -> ca.Function:
        """The symbolic (``SX``) version of function ``name``, to call with ``SX`` arguments.

        Compiled functions cannot be composed symbolically; these can, and are
        inlined into the expression they are called in.
        """
        if name not in self._symbolic:
            raise IlcPinError(f"no function {name!r}; available: {', '.join(self._symbolic)}")
        return self._symbolic[name]

    def derived_function(self, name: str, build: Callable[[], ca.Function]) -> ca.Function:
        """A function composed from these regressors, cached and compiled beside them.

        Args:
            name: Cache name; include a version in it when ``build`` changes.
            build: Builds the symbolic function (called only on a cache miss).
        """
        if name in self._functions:
            return self._functions[name]
        f = self.derived_symbolic(name, build)
        if self.backend == "compiled":
            f = load_compiled({name: f}, self.folder, name)[0][name]
        self._functions[name] = f
        return f

    def has_derived(self, name: str) -> bool:
        """Whether :meth:`derived_function` ``name`` needs no compiler (loaded, or in the cache).

        A library in the cache is still checked when it is loaded (and rebuilt
        if it does not match its hash).
        """
        if name in self._functions or self.backend != "compiled":
            return True
        return (self.folder / f"{name}.so").is_file()

    def derived_symbolic(self, name: str, build: Callable[[], ca.Function]) -> ca.Function:
        """The symbolic form of :meth:`derived_function` (cached, not compiled).

        Evaluated on numbers it runs in CasADi's virtual machine.
        """
        if name not in self._symbolic:
            self._symbolic[name], _ = load_or_build(self.folder / f"{name}.casadi", build)
        return self._symbolic[name]

    def _task_function(self) -> ca.Function:
        if self.task_dim != self.n:
            raise TaskError(
                f"the task-space regressor needs a square Jacobian; this arm has {self.n} "
                f"joints and a {self.task_dim}-dimensional task. Use the joint-space "
                "Slotine–Li regressor for redundant arms."
            )
        return self.derived_function(
            "task", lambda: build_task_regressor(self._symbolic, self.n, self.task_dim)
        )

    def _call(self, name: str, *args: np.ndarray) -> np.ndarray:
        evaluator = self._evaluators.get(name)
        if evaluator is None:
            evaluator = self._evaluators[name] = Evaluator(self.function(name))
        return evaluator(*args)

    # ------------------------------------------------------------- regressors

    def slotine_li(
        self, q: np.ndarray, v: np.ndarray, vr: np.ndarray, ar: np.ndarray
    ) -> np.ndarray:
        """``Y`` with ``Y π = M(q) a_r + C(q, v) v_r + G(q)``, shape (n, p)."""
        return self._call("slotine_li", q, v, vr, ar)

    def momentum(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``Y_p`` with ``Y_p π = M(q) v``, shape (n, p)."""
        return self._call("momentum", q, v)

    def filtered_bias(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``Y_b`` with ``Y_b π = −C(q, v)ᵀ v + G(q)``, shape (n, p)."""
        return self._call("filtered_bias", q, v)

    def task(self, q: np.ndarray, v: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """``Y_x`` with ``Y_x π = M_x a + C_x b + G_x`` (square ``J`` only), shape (m, p)."""
        return self._call("task", q, v, a, b)

    def slotine_li_base(
        self, q: np.ndarray, v: np.ndarray, vr: np.ndarray, ar: np.ndarray
    ) -> np.ndarray:
        """Slotine–Li regressor in base coordinates, shape (n, r)."""
        return self._call("slotine_li_base", q, v, vr, ar)

    def momentum_base(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Momentum regressor in base coordinates, shape (n, r)."""
        return self._call("momentum_base", q, v)

    def filtered_bias_base(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Filtered-regression bias in base coordinates, shape (n, r)."""
        return self._call("filtered_bias_base", q, v)

    def mass_matrix(self, q: np.ndarray, psi: np.ndarray) -> np.ndarray:
        """``M̂(q)`` of the base estimate ``psi``, column by column from ``M q̇ = Y_p(q, q̇) Ψ``."""
        n = len(q)
        M = np.column_stack([self.momentum_base(q, e) @ psi for e in np.eye(n)])
        return 0.5 * (M + M.T)

    # ------------------------------------------------------------- kinematics

    def task_position(self, q: np.ndarray) -> np.ndarray:
        """Symbolic-path task coordinates ``x(q)``, shape (m,)."""
        return self._call("task_position", q)

    def task_jacobian(self, q: np.ndarray) -> np.ndarray:
        """Symbolic-path task Jacobian ``J(q)``, shape (m, n)."""
        return self._call("task_jacobian", q)

    def task_jacobian_dot(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Symbolic-path ``J̇(q, q̇)``, shape (m, n)."""
        return self._call("task_jacobian_dot", q, v)


def _load_base(path: Path) -> BaseParameters:
    with np.load(path, allow_pickle=False) as data:
        return BaseParameters(*(data[k] for k in _BASE_FIELDS))


def regressors(arm: Arm, backend: str = "auto", cache_dir: str | Path | None = None) -> Regressors:
    """The CasADi regressors of ``arm``, built once and cached on disk.

    Args:
        arm: The arm.
        backend: ``"auto"`` (compiled C where a compiler exists, else
            CasADi's virtual machine), ``"compiled"`` or ``"vm"``.
        cache_dir: Cache folder; defaults to ``$ILC_PIN_CACHE`` or
            ``~/.cache/ilc-pin``.
    """
    return Regressors.for_arm(arm, backend=backend, cache_dir=cache_dir)


def self_check(arm: Arm, states: int = 20, seed: int = 0, backend: str = "auto") -> float:
    """Largest relative residual of ``Y π`` against Pinocchio's RNEA at random states.

    Also checks the base regressor, ``Y_b Ψ_b``, against the same torques.
    """
    reg = regressors(arm, backend=backend)
    pi = arm.inertial_parameters()
    psi = reg.base.project(pi)
    rng = np.random.default_rng(seed)
    worst = 0.0
    for _ in range(states):
        q = arm.random_configuration(rng)
        v, a = rng.normal(size=(2, arm.nv))
        tau = arm.inverse_dynamics(q, v, a)
        scale = max(1.0, float(np.abs(tau).max()))
        for estimate in (reg.slotine_li(q, v, v, a) @ pi, reg.slotine_li_base(q, v, v, a) @ psi):
            worst = max(worst, float(np.abs(estimate - tau).max()) / scale)
    return worst
