"""The cost ``V`` of a trial (paper eq. 7): tracking error plus interaction force.

``V = ∫_{t₀}^{t_f} (x − x_t)ᵀ Q (x − x_t) + f_extᵀ R f_ext dt``, integrated by
the trapezoidal rule over the recorded samples.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .arrays import Matrix, positive_definite, show
from .errors import InputError


@dataclass(frozen=True)
class CostParts:
    """``V`` and its two parts.

    Attributes:
        tracking: ``∫ (x − x_t)ᵀ Q (x − x_t) dt``.
        force: ``∫ f_extᵀ R f_ext dt``.
    """

    tracking: float
    force: float

    @property
    def total(self) -> float:
        """``V = tracking + force``."""
        return self.tracking + self.force


@dataclass(frozen=True)
class Cost:
    """The weights ``Q``, ``R`` of eq. (7), scalars or matrices.

    Attributes:
        Q: Tracking weight, scalar, (m,) diagonal or (m, m).
        R: Force weight, scalar, (m,) diagonal or (m, m).
    """

    Q: Matrix | np.ndarray = 1.0
    R: Matrix | np.ndarray = 1.0

    def __post_init__(self) -> None:
        for name in ("Q", "R"):
            value = getattr(self, name)
            try:
                array = np.asarray(value, dtype=float)
                good = array.ndim <= 2 and bool(np.all(np.isfinite(array)))
            except (TypeError, ValueError):
                good = False
            if not good:
                raise InputError(
                    f"{name} must be finite: a scalar, a diagonal or a square matrix; "
                    f"got {show(value)}"
                )

    def matrices(self, m: int) -> tuple[np.ndarray, np.ndarray]:
        """``Q`` and ``R`` as (m, m) matrices.

        Raises:
            IlcPinError: A weight of the wrong shape or not symmetric positive definite.
        """
        return positive_definite(self.Q, m, "Q"), positive_definite(self.R, m, "R")

    def evaluate(
        self, t: np.ndarray, x: np.ndarray, x_t: np.ndarray, f_ext: np.ndarray
    ) -> CostParts:
        """``V`` of sampled signals.

        Args:
            t: Sample times [s], shape (K,).
            x: Task positions, shape (K, m).
            x_t: Task trajectory, shape (K, m).
            f_ext: Interaction forces [N], shape (K, m).

        Raises:
            InputError: Arrays of shapes that do not fit together.
        """
        x, f_ext = np.asarray(x, dtype=float), np.asarray(f_ext, dtype=float)
        if x.ndim != 2 or f_ext.shape != x.shape:
            raise InputError(
                f"x and f_ext must both have shape (K, m); got {x.shape} and {f_ext.shape}"
            )
        tracking, force = self.evaluate_batch(t, x[:, None, :], x_t, f_ext[:, None, :])
        return CostParts(float(tracking[0]), float(force[0]))

    def evaluate_batch(
        self, t: np.ndarray, x: np.ndarray, x_t: np.ndarray, f_ext: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The two parts of ``V`` for a batch of P trials sampled at common times.

        Args:
            t: Sample times [s], shape (K,).
            x: Task positions, shape (K, P, m).
            x_t: Task trajectory, shape (K, m).
            f_ext: Interaction forces [N], shape (K, P, m).

        Returns:
            ``(tracking, force)``, each of shape (P,).

        Raises:
            InputError: Arrays of shapes that do not fit together.
        """
        t, x, x_t, f_ext = (np.asarray(a, dtype=float) for a in (t, x, x_t, f_ext))
        K = len(t) if t.ndim == 1 else -1
        if K < 0 or x.ndim != 3 or len(x) != K or x_t.shape != (K, x.shape[-1]):
            raise InputError(
                f"t (K,), x (K, P, m) and x_t (K, m) do not fit: got {t.shape}, {x.shape}, "
                f"{x_t.shape}"
            )
        if f_ext.shape != x.shape:
            raise InputError(f"f_ext must have the shape of x, {x.shape}; got {f_ext.shape}")
        Q, R = self.matrices(x.shape[-1])
        e = x - x_t[:, None, :]
        tracking = np.einsum("kpi,ij,kpj->kp", e, Q, e)
        force = np.einsum("kpi,ij,kpj->kp", f_ext, R, f_ext)
        return np.trapezoid(tracking, t, axis=0), np.trapezoid(force, t, axis=0)
