"""Robust kernels (M-estimators) for the batched factors, by iteratively reweighted least squares.

A robust factor replaces the cost ``||e_w||^2`` of its whitened residual ``e_w = W e``
(``r = ||e_w||``) by ``2 rho(r)``; ``rho`` is GTSAM's ``mEstimator`` loss (``rho(r) = r^2 / 2``
is the Gaussian), so the cost of the smoother stays ``sum ||e_w||^2`` for Gaussian factors and
``sum 2 rho(r)`` for robust ones, exactly twice GTSAM's ``NonlinearFactor::error``.

=========  ====================================================  ==========================
kernel     rho(r)                                                weight w(r) = rho'(r) / r
=========  ====================================================  ==========================
Huber      ``r^2/2`` if ``r <= k``, else ``k r - k^2/2``         ``1`` or ``k / r``
Cauchy     ``k^2/2 log(1 + r^2/k^2)``                            ``k^2 / (k^2 + r^2)``
=========  ====================================================  ==========================

IRLS, as GTSAM's ``noiseModel.Robust.WhitenSystem`` does it: at every Gauss-Newton/LM
iteration the weight ``w`` of each factor is computed from its whitened residual at the
**current** estimate, and ``sqrt(w)`` scales both the whitened residual and the whitened
Jacobian, ``e_r = sqrt(w) e_w``, ``H_r = sqrt(w) H_w``; the normal equations are then the
weighted ones, ``sum w H_w^T H_w dx = -sum w H_w^T e_w``.

FEJ consistency (DESIGN.md, "FEJ semantics"). The weight is a function of the residual, and
the residual is always evaluated at the current estimate; only the Jacobian moves to the
mixed point. So with FEJ: ``e_r = sqrt(w(||W e(x)||)) W e(x)`` and
``H_r = sqrt(w(||W e(x)||)) W H(x_mixed)``; no second estimate of any state enters through the
weight (it is a scalar per factor, not a linearization of the state). At marginalization the
weights of the marginalized factors at the current estimate enter the prior, as the
information of a robust factor at that point (GTSAM's ``Marginals`` do the same).

The thresholds are in units of the whitened residual norm. For a Gaussian inlier of ``m``
components ``r^2 ~ chi2(m)``, so a fixed ``k = 1.345`` (GTSAM's Huber default, tuned for a
scalar residual) would down-weight most inliers of a 3-row stereo factor and shrink the
reported covariance; :func:`robust_kernel` therefore sets ``k = sqrt(chi2.ppf(prob, m))``
(default ``prob = 0.95``): 95 % of inliers keep weight 1 under Huber.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Huber", "Cauchy", "robust_kernel", "ROBUST_KINDS"]


@dataclass(frozen=True)
class Huber:
    """Huber M-estimator with threshold ``k`` on the whitened residual norm (GTSAM's ``mEstimator.Huber``)."""

    k: float

    def __post_init__(self):
        if not (np.isfinite(self.k) and self.k > 0):
            raise ValueError(f"Huber threshold k must be finite and positive, got {self.k}")

    def weight(self, r: np.ndarray) -> np.ndarray:
        """``w(r) = 1`` for ``r <= k``, ``k / r`` beyond."""
        r = np.abs(np.asarray(r, dtype=float))
        return np.where(r <= self.k, 1.0, self.k / np.maximum(r, self.k))

    def loss(self, r: np.ndarray) -> np.ndarray:
        """``rho(r) = r^2 / 2`` for ``r <= k``, ``k r - k^2 / 2`` beyond."""
        r = np.abs(np.asarray(r, dtype=float))
        return np.where(r <= self.k, 0.5 * r * r, self.k * r - 0.5 * self.k * self.k)

    def gtsam(self):
        import gtsam

        return gtsam.noiseModel.mEstimator.Huber.Create(self.k)


@dataclass(frozen=True)
class Cauchy:
    """Cauchy (Lorentzian) M-estimator with scale ``k`` (GTSAM's ``mEstimator.Cauchy``)."""

    k: float

    def __post_init__(self):
        if not (np.isfinite(self.k) and self.k > 0):
            raise ValueError(f"Cauchy scale k must be finite and positive, got {self.k}")

    def weight(self, r: np.ndarray) -> np.ndarray:
        """``w(r) = k^2 / (k^2 + r^2)``."""
        r = np.asarray(r, dtype=float)
        k2 = self.k * self.k
        return k2 / (k2 + r * r)

    def loss(self, r: np.ndarray) -> np.ndarray:
        """``rho(r) = k^2 / 2 log(1 + r^2 / k^2)``."""
        r = np.asarray(r, dtype=float)
        k2 = self.k * self.k
        return 0.5 * k2 * np.log1p(r * r / k2)

    def gtsam(self):
        import gtsam

        return gtsam.noiseModel.mEstimator.Cauchy.Create(self.k)


ROBUST_KINDS = {"huber": Huber, "cauchy": Cauchy}


def robust_kernel(spec, dof: int, prob: float = 0.95):
    """A robust kernel from ``spec``: ``None`` (Gaussian), a :class:`Huber`/:class:`Cauchy`
    instance (returned as is), or ``"huber"``/``"cauchy"`` with ``k = sqrt(chi2.ppf(prob, dof))``.

    ``dof`` is the residual dimension of the factor the kernel goes on.
    """
    if spec is None or isinstance(spec, (Huber, Cauchy)):
        return spec
    if isinstance(spec, str):
        cls = ROBUST_KINDS.get(spec.strip().lower())
        if cls is None:
            raise ValueError(f"unknown robust kernel {spec!r}; choose from {', '.join(ROBUST_KINDS)} or None")
        if not 0.0 < prob < 1.0:
            raise ValueError(f"robust kernel probability must be in (0, 1), got {prob}")
        from scipy.stats import chi2

        return cls(float(np.sqrt(chi2.ppf(prob, int(dof)))))
    raise TypeError(f"robust must be None, 'huber', 'cauchy', Huber(k) or Cauchy(k); got {type(spec).__name__}")


def reweight(robust, e_w: np.ndarray) -> np.ndarray:
    """``sqrt(w)`` (N,) of each factor from its whitened residual ``e_w`` (N, m) at the current estimate."""
    return np.sqrt(robust.weight(np.linalg.norm(e_w, axis=1)))


def robust_cost(robust, e_w: np.ndarray) -> float:
    """``sum ||e_w||^2`` (Gaussian, ``robust=None``) or ``sum 2 rho(||e_w||)``."""
    if robust is None:
        return float(np.einsum("ij,ij->", e_w, e_w))
    return float(2.0 * np.sum(robust.loss(np.linalg.norm(e_w, axis=1))))
