"""Learning the target impedance together with the reference: its coordinates, bounds and checks.

With ``[learning] impedance = ["G_D", "C_D"]`` the learner searches
``z = [θ, η]``: θ the reference's parameters, then η, natural logarithms of
factors on the scenario's impedance (``η = 0`` is the scenario's), one per
coordinate (the whole matrix scaled), or with ``impedance_per_axis`` one per
task axis of a diagonal impedance. Logarithms keep every parameter
positive, and make a trust-region step of 0.4 a factor of 1.5: the same
size of step as 0.4 m of the reference's.

When both ``C_D`` and ``G_D`` are learned, their coordinates are the
factors on the two roots Ξ and Ω of ``s² − C' s + G' = 0`` (eq. 15), not on
``C_D`` and ``G_D``: ``C_D = M_D (Ξ + Ω)``, ``G_D = M_D Ξ Ω``. Every η then
gives a real, positive factorisation, and the critically damped impedances
(Ξ = Ω), where the best one often lies, are inside the search space instead
of on its edge. Their order is ``M_D`` (if learned), then Ξ, Ω; otherwise the
order of :data:`NAMES`.

A candidate is refused before its trial (the learner is told it failed; no
trial is spent) when a factor leaves ``[1/FACTOR_RANGE, FACTOR_RANGE]``, or
when its impedance has no real, positive factorisation (one of ``C_D``,
``G_D`` learned alone).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..control.impedance import TargetImpedance
from ..errors import ConfigError, IlcPinError

FACTOR_RANGE = 10.0
"""The largest factor (and its inverse) a learned parameter may move from the scenario's."""

NAMES = ("M_D", "C_D", "G_D")
"""The parameters that can be learned, in the order of the scenario's ``[impedance]``."""


@dataclass(frozen=True)
class ImpedanceSearch:
    """The impedance part of the learned vector ``z = [θ, η]``.

    Args:
        base: The scenario's target impedance (``η = 0``).
        names: The learned parameters, a subset of :data:`NAMES`.
        per_axis: One factor per task axis (diagonal impedances) instead of one per coordinate.
        xi: The scenario's choice of root for Ξ (``"larger"`` or ``"smaller"``).
        n_theta: The reference's parameters, the first entries of ``z``.
    """

    base: TargetImpedance
    names: tuple[str, ...]
    per_axis: bool
    xi: str
    n_theta: int

    def __post_init__(self) -> None:
        diagonal = ("M_D", "C_D", "G_D") if self.roots else self.names
        for name in diagonal if (self.per_axis or self.roots) else ():
            matrix = getattr(self.base, name)
            if not np.allclose(matrix, np.diag(np.diag(matrix))):
                raise ConfigError(
                    f"[learning] impedance: learning {', '.join(self.names)} "
                    f"{'per axis ' if self.per_axis else ''}needs a diagonal {name}; got "
                    f"{matrix.tolist()}"
                )

    @property
    def roots(self) -> bool:
        """Whether C_D and G_D are learned together, as the roots Ξ, Ω."""
        return {"C_D", "G_D"} <= set(self.names)

    @property
    def coordinates(self) -> tuple[str, ...]:
        """What each factor of η scales, in order (see the module)."""
        if self.roots:
            return (("M_D",) if "M_D" in self.names else ()) + ("Ξ", "Ω")
        return tuple(name for name in NAMES if name in self.names)

    @property
    def size(self) -> int:
        """Entries of η."""
        return len(self.coordinates) * (self.base.dim if self.per_axis else 1)

    def split(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """θ and η of ``z`` (…, n_θ + size), along the last axis."""
        z = np.asarray(z, dtype=float)
        return z[..., : self.n_theta], z[..., self.n_theta :]

    def start(self, theta: np.ndarray) -> np.ndarray:
        """``z`` of a θ with the scenario's impedance."""
        return np.concatenate([np.asarray(theta, dtype=float), np.zeros(self.size)])

    def factors(self, eta: np.ndarray) -> dict[str, np.ndarray]:
        """The factor on each coordinate, per task axis, (m,) each."""
        m = self.base.dim
        rows = np.exp(np.asarray(eta, dtype=float)).reshape(len(self.coordinates), -1)
        return {
            name: np.broadcast_to(row, (m,)).copy()
            for name, row in zip(self.coordinates, rows, strict=True)
        }

    def problem(self, eta: np.ndarray) -> str:
        """Why the impedance of η cannot be run (a factor out of range, no factorisation), or ""."""
        for name, factor in self.factors(eta).items():
            if np.any(factor > FACTOR_RANGE) or np.any(factor < 1 / FACTOR_RANGE):
                return (
                    f"the learned {name} would be {_show(factor)} × the scenario's, beyond the "
                    f"range 1/{FACTOR_RANGE:g} to {FACTOR_RANGE:g}"
                )
        try:
            self.impedance(eta)
        except IlcPinError as e:
            return f"the learned impedance {self.describe(eta)} cannot be realised: {e}"
        return ""

    def matrices(self, eta: np.ndarray) -> dict[str, np.ndarray]:
        """``M_D``, ``C_D`` and ``G_D`` of η."""
        factors = self.factors(eta)
        matrices = {name: getattr(self.base, name).copy() for name in NAMES}
        for name in ("M_D", "C_D", "G_D"):
            if name in factors:
                scale = np.sqrt(factors[name])  # D M D, D = diag(√f): a diagonal scaled per axis
                matrices[name] = scale[:, None] * matrices[name] * scale[None, :]
        if self.roots:
            mass = np.diag(matrices["M_D"])
            xi = np.diag(self.base.Xi) * factors["Ξ"]
            omega = np.diag(self.base.Omega) * factors["Ω"]
            matrices["C_D"] = np.diag(mass * (xi + omega))
            matrices["G_D"] = np.diag(mass * xi * omega)
        return matrices

    def impedance(self, eta: np.ndarray) -> TargetImpedance:
        """The target impedance of η.

        Raises:
            UnstableGains: It has no real, positive factorisation.
        """
        return TargetImpedance.create(**self.matrices(eta), dim=self.base.dim, xi=self.xi)

    def describe(self, eta: np.ndarray) -> dict[str, list[float]]:
        """The learned parameters' values per axis (their diagonals), for summaries and tables."""
        matrices = self.matrices(eta)
        return {name: [float(v) for v in np.diag(matrices[name])] for name in self.names}


def _show(values: np.ndarray) -> str:
    return "/".join(f"{v:.3g}" for v in values)
