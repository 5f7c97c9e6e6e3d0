"""The force sensor between the environment and the controller."""

from __future__ import annotations

import numpy as np

from ..arrays import Vector, checked_number, floats, show
from ..errors import InputError


class ForceSensor:
    """Measured force = true force + bias + Gaussian noise (seeded).

    Args:
        noise_std: Standard deviation of the noise per axis [N].
        bias: Constant bias, scalar or per axis [N].
        seed: Seed of the noise generator, from 0 to 2⁶³ − 1; :meth:`reset` restarts it.
    """

    def __init__(self, noise_std: float = 0.0, bias: Vector = 0.0, seed: int | None = 0):
        self.noise_std = checked_number(noise_std, "ForceSensor noise_std [N]", low=0.0)
        self.bias = floats(bias, "ForceSensor bias must be numbers [N]")
        if self.bias.ndim > 1 or not np.all(np.isfinite(self.bias)):
            raise InputError(f"ForceSensor bias must be finite numbers [N]; got {show(bias)}")
        if seed is not None and (
            isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0
        ):
            raise InputError(f"ForceSensor seed must be an integer >= 0 or None; got {show(seed)}")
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
