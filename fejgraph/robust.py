"""Robust kernels (M-estimators): GTSAM's Huber and Cauchy losses, and the threshold they get here.

=========  ====================================================  ==========================
kernel     rho(r)                                                weight w(r) = rho'(r) / r
=========  ====================================================  ==========================
Huber      ``r^2/2`` if ``r <= k``, else ``k r - k^2/2``         ``1`` or ``k / r``
Cauchy     ``k^2/2 log(1 + r^2/k^2)``                            ``k^2 / (k^2 + r^2)``
=========  ====================================================  ==========================

``r = ||W e||`` is the whitened residual norm. The smoother takes them as GTSAM's robust noise
models (``.gtsam()``), which reweight each factor's rows by ``sqrt(w(r))`` at the current
residual (IRLS); under FEJ the weight is a scalar of the residual at the current estimate, so no
second estimate of a state enters through it (:mod:`fejgraph.engine.linearize`). The front end's
pose refinement (:mod:`fejgraph.frontend.gating`) uses the weights directly.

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
