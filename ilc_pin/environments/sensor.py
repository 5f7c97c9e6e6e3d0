"""The force sensor between the environment and the controller."""

from __future__ import annotations

import numpy as np

from ..arrays import Vector
from ..errors import IlcPinError


class ForceSensor:
    """Measured force = true force + bias + Gaussian noise (seeded).

    Args:
        noise_std: Standard deviation of the noise per axis [N].
        bias: Constant bias, scalar or per axis [N].
        seed: Seed of the noise generator, from 0 to 2⁶³ − 1; :meth:`reset` restarts it.
    """

    def __init__(self, noise_std: float = 0.0, bias: Vector = 0.0, seed: int | None = 0):
        if noise_std < 0:
            raise IlcPinError(f"noise_std must be >= 0, got {noise_std}")
        self.noise_std = float(noise_std)
        self.bias = np.asarray(bias, dtype=float)
        self.seed = seed
        self.rng = np.random.default_rng(seed)

    def reset(self) -> None:
        """Restart the noise sequence, so that a trial is reproducible."""
        self.rng = np.random.default_rng(self.seed)

    def measure(self, f: np.ndarray) -> np.ndarray:
        """The sensor's reading of the true force ``f``."""
        if self.noise_std == 0.0:
            return f + self.bias
        return f + self.bias + self.noise_std * self.rng.standard_normal(np.shape(f))
