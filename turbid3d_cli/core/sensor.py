"""Sensor model in EMVA 1288 form (research/optics.md §5.1).

    mu_e = k_e * L                                  (k_e from the white level)
    e    = Poisson(mu_e (1 + PRNU)) + N(0, read^2) + DSNU
    DN   = clip(round(K e + black), 0, 2^bits - 1),  K = (2^bits - 1) / full well
"""

from __future__ import annotations

import numpy as np

from ..config import SensorConfig


class Sensor:
    def __init__(self, cfg: SensorConfig, shape, *, seed, exposure=1.0, reference_radiance=1.0):
        self.cfg = cfg
        rng = np.random.default_rng([seed, 0x5E45])
        self.prnu = (1.0 + cfg.prnu * rng.standard_normal(shape)).astype(np.float32)
        self.dsnu = (cfg.dsnu_e * rng.standard_normal(shape)).astype(np.float32)
        self.k_e = cfg.white_level_e * exposure / reference_radiance

    def electrons(self, radiance):
        """Noise-free mean electrons (before PRNU) for a radiance image."""
        return np.asarray(radiance, np.float32) * np.float32(self.k_e)

    def digitize(self, mean_e, rng) -> np.ndarray:
        """One noisy exposure in DN (uint16, or uint8 for an 8-bit sensor)."""
        c = self.cfg
        mu = np.maximum(np.asarray(mean_e, np.float64) * self.prnu, 0)
        e = rng.poisson(mu).astype(np.float32)
        e += rng.standard_normal(mu.shape, dtype=np.float32) * np.float32(c.read_noise_e)
        e += self.dsnu
        e = np.minimum(e, np.float32(c.full_well_e))
        dn = np.rint(e * np.float32(c.gain_dn_per_e) + np.float32(c.black_level_dn))
        dn = np.clip(dn, 0, c.max_dn)
        return dn.astype(np.uint8 if c.bit_depth <= 8 else np.uint16)
