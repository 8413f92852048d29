"""Importance density fields (IDFs): truncated Gaussian mixtures, integrated exactly per pixel.

Each Gaussian has its mean uniform in the world, sigma uniform in [sigma_min, sigma_max] and a scale
uniform in [scale_min, scale_max]; it is truncated to the square box mean +- t*sigma (t = 3 by
default), which keeps the per-pixel integral separable and exact via erf.

Normalisation: every field has unit mass over the world (sum of phi * pixel area = 1), so phi is a
probability density in 1/m^2 and J_m = E_{q ~ phi_m}[min_i |p_i - q|^2] is the mean squared distance
(m^2) from a point of field m's importance to its nearest robot.  Fields are then comparable, which
is what the fair problem's max_m J_m needs.
"""
from __future__ import annotations

import numpy as np
from scipy.special import erf

from .config import Config, FieldsConfig, WorldConfig


def _axis_integral(edges_m: np.ndarray, mean_m: np.ndarray, sigma_m: np.ndarray, half_width_m: np.ndarray):
    """Integral of each 1-D truncated (unnormalised-by-truncation) Gaussian over each pixel.

    edges_m: (P+1,) pixel edges; returns (G, P): mass of N(mean, sigma) in [e_k, e_k+1] within the
    truncation box.
    """
    lo = np.clip(edges_m[None, :-1], (mean_m - half_width_m)[:, None], (mean_m + half_width_m)[:, None])
    hi = np.clip(edges_m[None, 1:], (mean_m - half_width_m)[:, None], (mean_m + half_width_m)[:, None])
    z = np.sqrt(2.0) * sigma_m[:, None]
    return 0.5 * (erf((hi - mean_m[:, None]) / z) - erf((lo - mean_m[:, None]) / z))


def gaussian_mixture(world: WorldConfig, means_m: np.ndarray, sigmas_m: np.ndarray, scales: np.ndarray,
                     truncation_sigmas: float) -> np.ndarray:
    """Per-pixel integral of sum_g scale_g * N(mean_g, sigma_g^2 I) over the world grid (rows, cols)."""
    n = world.size_px
    edges = np.arange(n + 1, dtype=np.float64) * world.resolution_m_per_px
    half = truncation_sigmas * sigmas_m
    gx = _axis_integral(edges, means_m[:, 0], sigmas_m, half)     # (G, cols)
    gy = _axis_integral(edges, means_m[:, 1], sigmas_m, half)     # (G, rows)
    return (gy * scales[:, None]).T @ gx                          # (rows, cols)


def normalise_unit_mass(mass_per_px: np.ndarray, world: WorldConfig) -> np.ndarray:
    """Turn per-pixel masses into a density (1/m^2) of unit total mass over the world."""
    total = mass_per_px.sum()
    if not total > 0:
        raise ValueError(f"field has no mass inside the world (total {total!r})")
    area = world.resolution_m_per_px ** 2
    return mass_per_px / (total * area)


def sample_mixture_params(rng: np.random.Generator, world: WorldConfig, fields: FieldsConfig, count: int):
    means = rng.uniform(0.0, world.size_m, size=(count, 2))
    sigmas = rng.uniform(fields.sigma_min_m, fields.sigma_max_m, size=count)
    scales = rng.uniform(fields.scale_min, fields.scale_max, size=count)
    return means, sigmas, scales


def generate_fields(cfg: Config, rng: np.random.Generator, num_fields: int | None = None,
                    gaussians_per_field: int | None = None) -> np.ndarray:
    """M unit-mass IDFs, shape (M, rows, cols), float64 density in 1/m^2; deterministic in ``rng``."""
    m = cfg.fields.num_fields if num_fields is None else num_fields
    g = cfg.fields.gaussians_per_field if gaussians_per_field is None else gaussians_per_field
    out = np.empty((m, cfg.world.size_px, cfg.world.size_px))
    for k in range(m):
        means, sigmas, scales = sample_mixture_params(rng, cfg.world, cfg.fields, g)
        # A mixture whose every Gaussian lies outside the world cannot occur: means are inside.
        out[k] = normalise_unit_mass(
            gaussian_mixture(cfg.world, means, sigmas, scales, cfg.fields.truncation_sigmas), cfg.world)
    return out
