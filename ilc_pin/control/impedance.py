"""Target impedance model (paper eq. 6) and its factorisation into Ξ, Ω.

The target model is ``M_D ẍ + C_D ẋ + G_D (x − x_r) = f_ext``. With
``C' = M_D⁻¹ C_D``, ``G' = M_D⁻¹ G_D``, ``F' = M_D⁻¹`` (eq. 15) and
positive-definite ``Ξ, Ω`` such that ``Ξ + Ω = C'`` and ``Ξ Ω = G'``, the
impedance error ``e = ẍ + C'ẋ + G'(x − x_r) − F' f_ext`` equals
``ε̇ + Ω ε`` (eq. 19) for

* the auxiliary filter ``ẋ_a = −Ω x_a + G' x_r + F' f_ext`` (the paper's
  eq. 16 writes Ξ here, a typo: with Ξ, ``e`` would not equal ``ε̇ + Ω ε``;
  see docs/method.md §2), and
* ``ε = ẋ + Ξ x − x_a`` (eq. 18), whose reference velocity is
  ``x_e = x_a − Ξ x`` with ``ẋ_e = ẋ_a − Ξ ẋ``.

The factors exist when ``C'`` and ``G'`` are simultaneously diagonalisable
with real eigenvectors (diagonal gains, or the same rotation of diagonal
gains): on each eigen-axis Ξ and Ω are the two roots of ``s² − c s + g = 0``,
real and positive iff ``c > 0``, ``g > 0`` and ``c² ≥ 4 g``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..arrays import Matrix, as_matrix
from ..errors import IlcPinError, UnstableGains


@dataclass(frozen=True)
class TargetImpedance:
    """The target model ``M_D ẍ + C_D ẋ + G_D (x − x_r) = f_ext`` (eq. 6) and its factors.

    Build with :meth:`create`. All matrices are (m, m).

    Attributes:
        M_D: Desired inertia [kg].
        C_D: Desired damping [N·s/m].
        G_D: Desired stiffness [N/m].
        C_prime: ``M_D⁻¹ C_D`` [1/s].
        G_prime: ``M_D⁻¹ G_D`` [1/s²].
        F_prime: ``M_D⁻¹`` [1/kg].
        Xi: Factor Ξ of eq. (16–18) [1/s].
        Omega: Factor Ω of eq. (16–19) [1/s].
    """

    M_D: np.ndarray
    C_D: np.ndarray
    G_D: np.ndarray
    C_prime: np.ndarray
    G_prime: np.ndarray
    F_prime: np.ndarray
    Xi: np.ndarray
    Omega: np.ndarray

    @property
    def dim(self) -> int:
        """Task dimension ``m``."""
        return len(self.M_D)

    @classmethod
    def create(
        cls,
        M_D: Matrix | np.ndarray,
        C_D: Matrix | np.ndarray,
        G_D: Matrix | np.ndarray,
        dim: int,
        xi: str = "larger",
    ) -> TargetImpedance:
        """Target impedance with gains given as scalars, diagonals or matrices.

        Args:
            M_D: Desired inertia, positive definite.
            C_D: Desired damping.
            G_D: Desired stiffness.
            dim: Task dimension ``m``.
            xi: Which root of ``s² − c s + g`` becomes Ξ on each axis:
                ``"larger"`` (the paper's simulation: Ξ = 3, Ω = 2 for
                M_D = 0.1, C_D = 0.5, G_D = 0.6) or ``"smaller"`` (its
                experiment: Ξ = 5, Ω = 6 for M_D = 1, C_D = 11, G_D = 30).

        Raises:
            UnstableGains: If the gains have no real positive factorisation,
                naming the axis and why.
        """
        M = as_matrix(M_D, dim, "M_D")
        C = as_matrix(C_D, dim, "C_D")
        G = as_matrix(G_D, dim, "G_D")
        if xi not in ("larger", "smaller"):
            raise IlcPinError(f"xi must be 'larger' or 'smaller', got {xi!r}")
        eigenvalues = np.linalg.eigvalsh(M)
        if not np.allclose(M, M.T) or eigenvalues[0] <= 0:
            raise UnstableGains(
                f"M_D must be symmetric positive definite (all eigenvalues > 0), got {M.tolist()}"
            )
        if eigenvalues[0] < 1e-9 * eigenvalues[-1]:
            raise UnstableGains(
                f"M_D is nearly singular (eigenvalues {eigenvalues.tolist()}); give every axis "
                "a desired inertia of a similar size"
            )
        F = np.linalg.inv(M)
        Cp, Gp = F @ C, F @ G
        if not (np.all(np.isfinite(Cp)) and np.all(np.isfinite(Gp))):
            raise UnstableGains("M_D⁻¹ C_D or M_D⁻¹ G_D overflows; choose gains of moderate size")
        Xi, Omega = factorise(Cp, Gp, larger_xi=(xi == "larger"))
        return cls(M, C, G, Cp, Gp, F, Xi, Omega)

    def filter_factors(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``Ω = V diag(ω) V⁻¹``: ``(ω (m,), V (m, m), V⁻¹ (m, m))``, real (Ω is diagonalisable).

        Ω is built from real eigenvectors with positive roots (:func:`factorise`),
        so the decomposition is real; the filter step over any period follows
        from it (:meth:`filter_step`).
        """
        omega, V = np.linalg.eig(self.Omega)
        V = np.real(V)
        return np.real(omega), V, np.linalg.inv(V)

    def filter_step(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """The auxiliary filter ``ẋ_a = −Ω x_a + u`` (eq. 16) over ``dt`` with ``u`` held, exactly.

        ``x_a(t + dt) = Φ x_a(t) + Γ_u u`` with ``Φ = e^{−Ω dt}`` and
        ``Γ_u = Ω⁻¹ (I − e^{−Ω dt})``, from the eigen-decomposition of Ω.

        Returns:
            ``(Φ, Γ_u)``, each (m, m).
        """
        omega, V, V_inv = self.filter_factors()
        decay = np.exp(-omega * dt)
        return (V * decay) @ V_inv, (V * ((1 - decay) / omega)) @ V_inv


def factorise(
    C_prime: np.ndarray, G_prime: np.ndarray, larger_xi: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Positive-definite Ξ, Ω with ``Ξ + Ω = C'`` and ``Ξ Ω = G'``.

    Args:
        C_prime: ``M_D⁻¹ C_D``, shape (m, m).
        G_prime: ``M_D⁻¹ G_D``, shape (m, m).
        larger_xi: Give Ξ the larger root on each axis.

    Raises:
        UnstableGains: ``C'`` and ``G'`` not simultaneously diagonalisable, or
            an axis where the roots are complex or not positive.
    """
    m = len(C_prime)
    diagonal = np.allclose(C_prime, np.diag(np.diag(C_prime))) and np.allclose(
        G_prime, np.diag(np.diag(G_prime))
    )
    V = np.eye(m) if diagonal else _common_eigenvectors(C_prime, G_prime)
    if V is None:
        raise UnstableGains(
            "M_D⁻¹C_D and M_D⁻¹G_D are not simultaneously diagonalisable with real "
            "eigenvectors: no Ξ, Ω with Ξ + Ω = C', ΞΩ = G'. Use diagonal gains, or the "
            "same rotation of diagonal gains."
        )
    Vinv = np.linalg.inv(V)
    c_diag, g_diag = Vinv @ C_prime @ V, Vinv @ G_prime @ V
    xi, omega = np.empty(m), np.empty(m)
    for axis, (c, g) in enumerate(zip(np.diag(c_diag), np.diag(g_diag), strict=True)):
        if c <= 0 or g <= 0:
            raise UnstableGains(
                f"axis {axis}: C' = {c:g}, G' = {g:g}; both must be positive for positive Ξ, Ω"
            )
        disc = c * c - 4 * g
        if disc < -1e-12 * c * c:
            raise UnstableGains(
                f"axis {axis}: C_D² < 4 M_D G_D (C'² = {c * c:g} < 4 G' = {4 * g:g}): no real "
                "Ξ, Ω; raise the damping C_D or lower the stiffness G_D"
            )
        root = np.sqrt(max(disc, 0.0))
        big, small = 0.5 * (c + root), 0.5 * (c - root)
        xi[axis], omega[axis] = (big, small) if larger_xi else (small, big)
    return V @ np.diag(xi) @ Vinv, V @ np.diag(omega) @ Vinv


def _common_eigenvectors(A: np.ndarray, B: np.ndarray) -> np.ndarray | None:
    """Real eigenvectors shared by ``A`` and ``B``, or None if there are none.

    The eigenvectors of a generic combination ``A + c B`` are the common ones;
    a combination whose eigenvalues happen to tie gives an arbitrary basis of
    the tied space, so several coefficients are tried.
    """
    for c in (0.6180339887, 1.4142135624, 0.2718281828, 3.1415926536):
        values, V = np.linalg.eig(A + c * B)
        if np.abs(np.imag(values)).max() > 1e-12 or np.abs(np.imag(V)).max() > 1e-12:
            continue
        V = np.real(V)
        Vinv = np.linalg.inv(V)
        if all(
            np.allclose(D, np.diag(np.diag(D)), atol=1e-9 * max(1.0, np.abs(D).max()))
            for D in (Vinv @ A @ V, Vinv @ B @ V)
        ):
            return V
    return None
