"""Relations between a real hyper-catadioptric system and the sphere model (Puig et al. 2011, Sect. 4.3).

A hyperbolic mirror with foci distance d and latus rectum 4p maps to (eq. 30)
    xi = d / sqrt(d^2 + 4 p^2),   psi = (d + 2 p) / sqrt(d^2 + 4 p^2),
so xi^2 + (psi - xi)^2 = 1, i.e. psi = xi + sqrt(1 - xi^2), and 2 p = d sqrt(1 - xi^2) / xi.
The sphere model's focal length is f = (psi - xi) f_c = f_c sqrt(1 - xi^2) (eqs. 29, 31), so the
real camera's focal length is f_c = f / sqrt(1 - xi^2) (eq. 32), infinite for the orthographic
camera of a para-catadioptric system (xi = 1). Lengths in any one unit; f and f_c in pixels.
"""
from __future__ import annotations

import math


def real_focal_length(f: float, xi: float) -> float:
    """f_c = f / sqrt(1 - xi^2) (eq. 32); inf at xi = 1."""
    if not 0.0 <= xi <= 1.0:
        raise ValueError(f"xi must lie in [0, 1] for a real catadioptric system, got {xi}")
    return math.inf if xi == 1.0 else f / math.sqrt(1.0 - xi * xi)


def sphere_from_mirror(d: float, p: float) -> tuple[float, float]:
    """(xi, psi) of a hyperbolic mirror with foci distance d > 0 and latus rectum 4 p (eq. 30)."""
    if d <= 0 or p < 0:
        raise ValueError(f"need d > 0 and p >= 0, got d={d}, p={p}")
    n = math.sqrt(d * d + 4 * p * p)
    return d / n, (d + 2 * p) / n


def psi_from_xi(xi: float) -> float:
    """psi = xi + sqrt(1 - xi^2), which eq. 30 implies."""
    if not 0.0 <= xi <= 1.0:
        raise ValueError(f"xi must lie in [0, 1], got {xi}")
    return xi + math.sqrt(1.0 - xi * xi)


def mirror_from_sphere(xi: float, d: float) -> float:
    """The mirror parameter p for a given xi in (0, 1] and foci distance d: 2 p = d sqrt(1 - xi^2) / xi.

    (xi, psi) fix only the ratio p / d; the scale d must come from the mirror's drawing."""
    if not 0.0 < xi <= 1.0 or d <= 0:
        raise ValueError(f"need 0 < xi <= 1 and d > 0, got xi={xi}, d={d}")
    return 0.5 * d * math.sqrt(1.0 - xi * xi) / xi
