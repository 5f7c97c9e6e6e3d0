"""CasADi symbolic dynamics over a Pinocchio model tree, and the regressors built from it.

pip's ``pin`` wheel has no ``pinocchio.casadi``, so this module walks the
parsed Pinocchio model itself (joint placements, joint axes, parents) and
writes the recursive Newton–Euler algorithm in CasADi ``SX`` with the
inertial parameters π symbolic. Everything is linear in π, so each regressor
is the exact Jacobian of a symbolic torque with respect to π.

Regressors (``n`` joints, ``p = 10 · n_bodies`` parameters):

* Slotine–Li ``Y(q, v, v_r, a_r)``, shape (n, p):
  ``Y π = M(q) a_r + C(q, v) v_r + G(q)``, with ``C`` the Christoffel
  matrix (``Ṁ − 2C`` skew; the one ``pin.computeCoriolisMatrix`` returns).
  ``C(q, v) w`` is symmetric bilinear in ``(v, w)`` and ``C(q, v) v`` is
  RNEA's velocity term ``h(q, v)``, so by polarisation
  ``C(q, v) w = ¼ [h(q, v + w) − h(q, v − w)]``.
* momentum ``Y_p(q, v)``: ``Y_p π = M(q) v``;
* filtered-regression bias ``Y_b(q, v)``: ``Y_b π = −C(q, v)ᵀ v + G(q)``,
  computed as ``−∂T/∂q + G`` since ``C(q, v)ᵀ v = ∂T/∂q`` for the kinetic
  energy ``T = ½ vᵀ M v`` (DESIGN item 6: ``M q̈ + C q̇ + G = ṗ − Cᵀ q̇ + G``);
* task space ``Y_x(q, v, a, b)`` for square ``J`` (paper Property 3, eq. 25):
  ``Y_x π = M_x a + C_x b + G_x = J⁻ᵀ Y(q, v, J⁻¹ b, J⁻¹(a − J̇ J⁻¹ b)) π``.

Base parameters (DESIGN item 7): the columns of regressors stacked at random
states are rank deficient; a QR decomposition with column pivoting
(Gautier–Khalil) picks independent columns ``Y_b = Y[:, independent]`` and the
map ``Ψ_b = B π`` with ``Y π = Y_b Ψ_b`` for every state.

Functions are built once per model and cached on disk, keyed by a hash of the
model structure (inertias excluded: a perturbed copy of an arm shares its
cache). With a C compiler present they are also compiled to a shared library.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np
import pinocchio as pin
import scipy.linalg

from .errors import IlcPinError, TaskError

if TYPE_CHECKING:
    from .robot import Arm

SYMBOLIC_VERSION = "1"
"""Bumped whenever generated functions change, so that old caches are ignored."""

_SNAP = 1e-15  # numeric constants below this are structural zeros


def default_cache_dir() -> Path:
    """``$ILC_PIN_CACHE`` if set, else ``$XDG_CACHE_HOME/ilc-pin`` or ``~/.cache/ilc-pin``."""
    if "ILC_PIN_CACHE" in os.environ:
        return Path(os.environ["ILC_PIN_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "ilc-pin"


def model_fingerprint(model: pin.Model, ee_frame_id: int, task: str) -> str:
    """Hash of the model structure, the end-effector frame and the task.

    Inertias are left out: the regressors do not depend on them.
    """
    h = hashlib.sha256()
    h.update(
        f"ilc-pin-symbolic-{SYMBOLIC_VERSION}|casadi-{ca.CasadiMeta.version()}|{task}|".encode()
    )
    for j in range(1, model.njoints):
        joint = model.joints[j]
        h.update(f"{model.parents[j]}|{joint.shortname()}|".encode())
        h.update(np.round(_joint_axis(joint), 15).tobytes())
        h.update(np.round(model.jointPlacements[j].homogeneous, 15).tobytes())
    frame = model.frames[ee_frame_id]
    h.update(f"{frame.parentJoint}|".encode())
    h.update(np.round(frame.placement.homogeneous, 15).tobytes())
    h.update(np.round(np.array(model.gravity.linear), 15).tobytes())
    return h.hexdigest()[:20]


def _joint_axis(joint: pin.JointModel) -> np.ndarray:
    """Unit axis of a 1-DoF revolute or prismatic joint, in its joint frame."""
    kind = joint.shortname()
    if kind.endswith("Unaligned"):
        axis = np.array(joint.extract().axis, dtype=float)
        return axis / np.linalg.norm(axis)
    return np.eye(3)["XYZ".index(kind[-1])]


def _snap(array: np.ndarray) -> np.ndarray:
    out = np.array(array, dtype=float)
    out[np.abs(out) < _SNAP] = 0.0
    return out


class SymbolicArm:
    """Symbolic kinematics and dynamics of a Pinocchio model, linear in symbolic π.

    Args:
        model: Model whose joints are all 1-DoF revolute or prismatic.
        ee_frame_id: Index of the end-effector frame.
        task: ``"xy"``, ``"xyz"`` or ``"pose"``.

    Attributes:
        pi: Symbolic inertial parameters, shape (10 · n_bodies,).
    """

    def __init__(self, model: pin.Model, ee_frame_id: int, task: str):
        self.n = int(model.nv)
        self.n_bodies = int(model.njoints - 1)
        self.task = task
        self.pi = ca.SX.sym("pi", 10 * self.n_bodies)
        self._parents = [int(model.parents[j]) for j in range(1, model.njoints)]
        self._revolute = []
        self._axes = []
        self._rotations = []
        self._translations = []
        self._v_index = []
        for j in range(1, model.njoints):
            joint = model.joints[j]
            self._revolute.append(joint.shortname()[len("JointModel")] == "R")
            self._axes.append(_joint_axis(joint))
            self._rotations.append(_snap(model.jointPlacements[j].rotation))
            self._translations.append(_snap(model.jointPlacements[j].translation))
            self._v_index.append(int(joint.idx_v))
        frame = model.frames[ee_frame_id]
        self._ee_joint = int(frame.parentJoint)
        self._ee_rotation = _snap(frame.placement.rotation)
        self._ee_translation = _snap(frame.placement.translation)
        self._gravity = np.array(model.gravity.linear, dtype=float)

    # ------------------------------------------------------------ kinematics

    def local_placements(self, q: ca.SX) -> list[tuple[ca.SX, ca.SX]]:
        """``(R, p)`` of each joint frame in its parent's frame at ``q``."""
        return [self._local_placement(k, q[self._v_index[k]]) for k in range(self.n_bodies)]

    def _local_placement(self, k: int, qk: ca.SX) -> tuple[ca.SX, ca.SX]:
        R0 = ca.DM(self._rotations[k])
        p0 = ca.DM(self._translations[k])
        axis = self._axes[k]
        if self._revolute[k]:
            K = ca.DM(pin.skew(axis))
            Rj = ca.DM.eye(3) + ca.sin(qk) * K + (1 - ca.cos(qk)) * ca.DM(K @ K)
            return ca.mtimes(R0, Rj), ca.SX(p0)
        return ca.SX(R0), p0 + ca.mtimes(R0, ca.DM(axis)) * qk

    def world_placements(self, q: ca.SX) -> list[tuple[ca.SX, ca.SX]]:
        """``(R, p)`` of each joint frame in the world frame at ``q``."""
        world: list[tuple[ca.SX, ca.SX]] = []
        for k, (R, p) in enumerate(self.local_placements(q)):
            parent = self._parents[k]
            if parent == 0:
                world.append((R, p))
            else:
                Rp, pp = world[parent - 1]
                world.append((ca.mtimes(Rp, R), pp + ca.mtimes(Rp, p)))
        return world

    def ee_placement(self, q: ca.SX) -> tuple[ca.SX, ca.SX]:
        """``(R, p)`` of the end-effector frame in the world frame."""
        if self._ee_joint == 0:
            return ca.SX(ca.DM(self._ee_rotation)), ca.SX(ca.DM(self._ee_translation))
        R, p = self.world_placements(q)[self._ee_joint - 1]
        return (
            ca.mtimes(R, ca.DM(self._ee_rotation)),
            p + ca.mtimes(R, ca.DM(self._ee_translation)),
        )

    def task_position(self, q: ca.SX) -> ca.SX:
        """Task coordinates ``x = φ(q)``, shape (m,)."""
        R, p = self.ee_placement(q)
        if self.task == "xy":
            return p[:2]
        if self.task == "xyz":
            return p
        return ca.vertcat(p, log3(R))

    # -------------------------------------------------------------- dynamics

    def _motion_subspace(self, k: int) -> tuple[ca.DM, ca.DM]:
        axis = ca.DM(self._axes[k])
        zero = ca.DM.zeros(3)
        return (zero, axis) if self._revolute[k] else (axis, zero)

    def _inertia_times(self, k: int, lin: ca.SX, ang: ca.SX) -> tuple[ca.SX, ca.SX]:
        """Spatial inertia of body ``k`` (symbolic π) times a motion ``(lin, ang)``."""
        b = self.pi[10 * k : 10 * k + 10]
        m, h = b[0], b[1:4]
        I_o = ca.vertcat(
            ca.horzcat(b[4], b[5], b[7]),
            ca.horzcat(b[5], b[6], b[8]),
            ca.horzcat(b[7], b[8], b[9]),
        )
        return m * lin - ca.cross(h, ang), ca.mtimes(I_o, ang) + ca.cross(h, lin)

    def spatial_velocities(
        self, placements: list[tuple[ca.SX, ca.SX]], v: ca.SX
    ) -> list[tuple[ca.SX, ca.SX]]:
        """Body spatial velocities ``(linear, angular)`` in the body frames."""
        vel: list[tuple[ca.SX, ca.SX]] = []
        for k, (R, p) in enumerate(placements):
            S_lin, S_ang = self._motion_subspace(k)
            vk = v[self._v_index[k]]
            parent = self._parents[k]
            if parent == 0:
                lin, ang = ca.SX.zeros(3), ca.SX.zeros(3)
            else:
                lin, ang = _act_inv(R, p, *vel[parent - 1])
            vel.append((lin + S_lin * vk, ang + S_ang * vk))
        return vel

    def rnea(
        self,
        placements: list[tuple[ca.SX, ca.SX]],
        v: ca.SX,
        a: ca.SX,
        with_gravity: bool,
    ) -> ca.SX:
        """Joint torques ``M a + h(q, v) (+ G)`` by recursive Newton–Euler, shape (n,)."""
        vel = self.spatial_velocities(placements, v)
        acc: list[tuple[ca.SX, ca.SX]] = []
        forces: list[list[ca.SX]] = []
        g = ca.DM(-self._gravity) if with_gravity else ca.DM.zeros(3)
        for k, (R, p) in enumerate(placements):
            S_lin, S_ang = self._motion_subspace(k)
            vk, ak = v[self._v_index[k]], a[self._v_index[k]]
            parent = self._parents[k]
            par = (ca.SX(g), ca.SX.zeros(3)) if parent == 0 else acc[parent - 1]
            lin, ang = _act_inv(R, p, *par)
            v_lin, v_ang = vel[k]
            # a_k = X a_parent + S q̈_k + v_k × (S q̇_k)
            j_lin, j_ang = S_lin * vk, S_ang * vk
            lin = lin + S_lin * ak + ca.cross(v_ang, j_lin) + ca.cross(v_lin, j_ang)
            ang = ang + S_ang * ak + ca.cross(v_ang, j_ang)
            acc.append((lin, ang))
            # f_k = I a_k + v_k ×* (I v_k)
            f_lin, f_ang = self._inertia_times(k, lin, ang)
            h_lin, h_ang = self._inertia_times(k, v_lin, v_ang)
            f_lin = f_lin + ca.cross(v_ang, h_lin)
            f_ang = f_ang + ca.cross(v_ang, h_ang) + ca.cross(v_lin, h_lin)
            forces.append([f_lin, f_ang])
        tau = [ca.SX(0)] * self.n
        for k in reversed(range(self.n_bodies)):
            S_lin, S_ang = self._motion_subspace(k)
            f_lin, f_ang = forces[k]
            tau[self._v_index[k]] = ca.dot(S_lin, f_lin) + ca.dot(S_ang, f_ang)
            parent = self._parents[k]
            if parent > 0:
                R, p = placements[k]
                Rf = ca.mtimes(R, f_lin)
                forces[parent - 1][0] = forces[parent - 1][0] + Rf
                forces[parent - 1][1] = (
                    forces[parent - 1][1] + ca.mtimes(R, f_ang) + ca.cross(p, Rf)
                )
        return ca.vertcat(*tau)

    def kinetic_energy(self, placements: list[tuple[ca.SX, ca.SX]], v: ca.SX) -> ca.SX:
        """Kinetic energy ``T = ½ Σ_k v_kᵀ I_k v_k`` (scalar)."""
        T = ca.SX(0)
        for k, (lin, ang) in enumerate(self.spatial_velocities(placements, v)):
            f_lin, f_ang = self._inertia_times(k, lin, ang)
            T = T + 0.5 * (ca.dot(lin, f_lin) + ca.dot(ang, f_ang))
        return T


def _act_inv(R: ca.SX, p: ca.SX, lin: ca.SX, ang: ca.SX) -> tuple[ca.SX, ca.SX]:
    """Motion ``(lin, ang)`` in the parent frame, expressed in the child frame ``(R, p)``."""
    return ca.mtimes(R.T, lin - ca.cross(p, ang)), ca.mtimes(R.T, ang)


def log3(R: ca.SX) -> ca.SX:
    """SO(3) logarithm ``θ u`` of a rotation matrix (valid for θ < π), shape (3,).

    Uses ``θ / sin θ`` with a series expansion near θ = 0, where the closed
    form is 0/0, so that values and derivatives stay finite at the identity.
    """
    w = 0.5 * ca.vertcat(R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1])
    s2 = ca.dot(w, w)  # sin²θ
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1)  # cos θ
    s = ca.sqrt(ca.fmax(s2, 1e-300))
    theta = ca.atan2(s, c)
    small = s2 < 1e-10
    # θ / sin θ = 1 + s²/6 + 3 s⁴/40 + ... for small angles
    ratio = ca.if_else(small, 1 + s2 / 6 + 3 * s2**2 / 40, theta / s)
    return ratio * w


@dataclass(frozen=True)
class BaseParameters:
    """Map from the full inertial parameters π to the base parameters Ψ_b.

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
_KINEMATICS = ("task_position", "task_jacobian", "task_jacobian_dot")


def build_functions(arm_model: pin.Model, ee_frame_id: int, task: str) -> dict[str, ca.Function]:
    """Build the CasADi functions of the regressors and task kinematics (no base ones)."""
    sym = SymbolicArm(arm_model, ee_frame_id, task)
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


def c_compiler() -> str:
    """The C compiler: ``$CC`` if set, else ``gcc`` or ``cc``.

    Raises:
        IlcPinError: If there is none.
    """
    compiler = shutil.which(os.environ.get("CC", "gcc")) or shutil.which("cc")
    if compiler is None:
        raise IlcPinError("no C compiler found (set CC, or use backend='vm')")
    return compiler


def compile_library(
    functions: list[ca.Function], folder: Path, name: str, extra_c: str = ""
) -> Path:
    """Generate C for ``functions`` (plus ``extra_c``) and compile it to ``folder/name.so``.

    The library is built in a temporary folder and renamed into place, so
    concurrent builders never see half a file.
    """
    compiler = c_compiler()
    with tempfile.TemporaryDirectory(dir=folder) as tmp:
        gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        for f in functions:
            gen.add(f)
        c_file = Path(gen.generate(tmp + os.sep))
        if extra_c:
            c_file.write_text(c_file.read_text() + extra_c)
        so_tmp = Path(tmp) / f"{name}.so"
        cmd = [compiler, "-O1", "-shared", "-fPIC", "-o", str(so_tmp), str(c_file), "-lm"]
        result = subprocess.run(cmd, capture_output=True, text=True)
        if result.returncode != 0:
            raise IlcPinError(f"compiling {name} failed: {result.stderr.strip()[:500]}")
        target = folder / f"{name}.so"
        os.replace(so_tmp, target)
    return target


class Regressors:
    """CasADi-built regressors and task kinematics of one arm, callable with NumPy arrays.

    Build with :meth:`for_arm` (or ``arm.regressors()``). Each method returns a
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
            cache_dir: Cache root (see :func:`default_cache_dir`).
        """
        if backend not in ("auto", "compiled", "vm"):
            raise IlcPinError(f"unknown backend {backend!r}; use 'auto', 'compiled' or 'vm'")
        folder = Path(cache_dir or default_cache_dir()) / arm.model_hash()
        folder.mkdir(parents=True, exist_ok=True)
        start = time.perf_counter()
        built = False
        names = [*_FULL, *_KINEMATICS, *(f"{k}_base" for k in _FULL)]
        base_file = folder / "base.npz"
        try:
            functions = {k: ca.Function.load(str(folder / f"{k}.casadi")) for k in names}
            with np.load(base_file) as data:
                base = BaseParameters(
                    data["independent"], data["dependent"], data["beta"], data["matrix"]
                )
        except (OSError, RuntimeError, KeyError):
            functions = build_functions(arm.model, arm.ee_frame_id, arm.task)
            base = sample_base_parameters(
                functions, arm.lower_limit, arm.upper_limit, 10 * arm.n_bodies
            )
            functions.update(base_functions(functions, base))
            for k, f in functions.items():
                atomic_save(f, folder / f"{k}.casadi")
            with tempfile.NamedTemporaryFile(dir=folder, suffix=".npz", delete=False) as tmp:
                np.savez(
                    tmp,
                    **{k: getattr(base, k) for k in ("independent", "dependent", "beta", "matrix")},
                )
            os.replace(tmp.name, base_file)
            built = True
        symbolic = dict(functions)
        used = "vm"
        if backend != "vm":
            try:
                functions, compiled_now = _load_compiled(functions, folder, "regressors")
                built = built or compiled_now
                used = "compiled"
            except IlcPinError as e:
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
        path = self.folder / f"{name}.casadi"
        try:
            f = ca.Function.load(str(path))
        except RuntimeError:
            f = build()
            atomic_save(f, path)
        self._symbolic[name] = f
        if self.backend == "compiled":
            f = _load_compiled({name: f}, self.folder, name)[0][name]
        self._functions[name] = f
        return f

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


class Evaluator:
    """Calls a CasADi function on NumPy arrays through preallocated buffers.

    ``Function.__call__`` converts every argument to a ``DM`` and back, which
    costs tens of microseconds; a function buffer reads and writes NumPy
    memory directly. Results are copies, safe to keep: a vector for a
    column output, a (rows, cols) matrix otherwise, and a tuple of those for
    a function with several outputs.

    Args:
        f: A function with dense inputs and dense outputs.
    """

    def __init__(self, f: ca.Function):
        self.name = f.name()
        self._inputs = [np.zeros(f.numel_in(i)) for i in range(f.n_in())]
        self._outputs: list[np.ndarray] = []
        self._vector: list[bool] = []
        for i in range(f.n_out()):
            rows, cols = f.size_out(i)
            self._outputs.append(np.zeros((cols, rows)))  # CasADi stores column-major
            self._vector.append(cols == 1)
        self._buffer, self._evaluate = f.buffer()
        for i, a in enumerate(self._inputs):
            self._buffer.set_arg(i, memoryview(a))  # type: ignore[call-arg, arg-type]
        for i, out in enumerate(self._outputs):
            self._buffer.set_res(i, memoryview(out))  # type: ignore[call-arg, arg-type]

    def __call__(self, *args: np.ndarray) -> Any:
        """Evaluate at NumPy arguments (flattened column-major, as CasADi reads them)."""
        if len(args) != len(self._inputs):
            raise IlcPinError(f"{self.name} takes {len(self._inputs)} arguments, got {len(args)}")
        for i, (a, target) in enumerate(zip(args, self._inputs, strict=True)):
            if type(a) is np.ndarray and a.shape == target.shape:
                target[:] = a  # the common case, without conversions
                continue
            a = np.asarray(a, dtype=float).ravel(order="F")
            if a.shape != target.shape:
                raise IlcPinError(
                    f"{self.name}: argument {i} must have {target.size} entries, got {a.size}"
                )
            target[:] = a
        self._evaluate()
        results = [
            out[0].copy() if vector else out.T.copy()
            for out, vector in zip(self._outputs, self._vector, strict=True)
        ]
        return results[0] if len(results) == 1 else tuple(results)


class Kernel:
    """A CasADi function evaluated in place, on NumPy arrays bound to its inputs and outputs.

    For the hot loops: no argument is copied or converted, so a call costs the
    function itself plus about a microsecond. Bound arrays must be C-contiguous
    float64 with the function's number of entries (a matrix argument is read
    column-major, so an array of shape (cols, rows) maps onto it directly).

    Args:
        f: A function with dense inputs and outputs.
    """

    def __init__(self, f: ca.Function):
        self.function = f
        self._buffer, self._evaluate = f.buffer()
        self._bound: dict[tuple[str, int], np.ndarray] = {}

    def bind_input(self, i: int, array: np.ndarray) -> None:
        """Read input ``i`` from ``array`` at every call."""
        self._check(array, self.function.numel_in(i), f"input {i}")
        self._bound["in", i] = array
        self._buffer.set_arg(i, memoryview(array))  # type: ignore[call-arg, arg-type]

    def bind_output(self, i: int, array: np.ndarray) -> None:
        """Write output ``i`` into ``array`` at every call."""
        self._check(array, self.function.numel_out(i), f"output {i}")
        self._bound["out", i] = array
        self._buffer.set_res(i, memoryview(array))  # type: ignore[call-arg, arg-type]

    def __call__(self) -> None:
        """Evaluate: read the bound inputs, write the bound outputs."""
        self._evaluate()

    def _check(self, array: np.ndarray, size: int, what: str) -> None:
        if array.dtype != np.float64 or not array.flags.c_contiguous or array.size != size:
            raise IlcPinError(
                f"{self.function.name()} {what} needs a contiguous float64 array of {size} "
                f"entries, got {array.dtype} of shape {array.shape}"
            )


def atomic_save(f: ca.Function, path: Path) -> None:
    """Save ``f`` to ``path`` through a temporary file, so concurrent readers never see half."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".casadi")
    os.close(fd)
    f.save(tmp)
    os.replace(tmp, path)


def _load_compiled(
    functions: dict[str, ca.Function], folder: Path, name: str
) -> tuple[dict[str, ca.Function], bool]:
    """The compiled versions of ``functions`` and whether they had to be compiled now.

    The shared library is compiled once per cache folder and reused after.
    """
    so = folder / f"{name}.so"
    compiled_now = not so.exists()
    if compiled_now:
        compile_library(list(functions.values()), folder, name)
    try:
        return {k: ca.external(f.name(), str(so)) for k, f in functions.items()}, compiled_now
    except RuntimeError as e:
        raise IlcPinError(f"could not load compiled regressors {so}: {e}") from e
