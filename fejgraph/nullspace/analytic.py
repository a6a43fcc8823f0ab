"""The analytic unobservable directions of VO and VINS at a state, in either chart.

For a world translation ``d``, a world rotation ``Exp(eps a)`` about the origin
(``T -> (Exp(eps a) R, Exp(eps a) t)``, ``p -> Exp(eps a) p``) and a scale ``(1 + eps)``:

=============  ========================  ======================  ===========  ==========
direction      pose, GTSAM ``[w; v]``    pose, world ``[w; dt]`` point        velocity
=============  ========================  ======================  ===========  ==========
translation d  ``[0; R^T d]``            ``[0; d]``              ``d``        ``0``
rotation a     ``[R^T a; R^T (a x t)]``  ``[R^T a; a x t]``      ``a x p``    ``a x v``
scale          ``[0; R^T t]``            ``[0; t]``              ``p``        ``v``
=============  ========================  ======================  ===========  ==========

biases 0 everywhere. VO: translation + rotation (Dong-Si eq. 37), plus scale for monocular VO;
VINS: translation + yaw ``a = e_z`` about gravity (Chen et al. eq. 49-51, 71). The charts:
:mod:`fejgraph.nullspace.charts`.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from custom_factors.lie import skew
from fejgraph.nullspace.charts import CHARTS

__all__ = ["POSE", "POINT", "VELOCITY", "BIAS", "GAUGE_SIGMAS", "analytic_nullspace"]

#: State kinds of :func:`analytic_nullspace`'s ``kinds`` mapping.
POSE, POINT, VELOCITY, BIAS = "pose", "point", "velocity", "bias"
#: sigmas ``[rot (rad) x3, trans (m) x3]`` of the prior on the first pose that fixes the VO gauge
#: (the 6 directions of :func:`analytic_nullspace`'s ``translation`` and ``rotation``)
GAUGE_SIGMAS = np.array([1e-3] * 3 + [1e-3] * 3)


def analytic_nullspace(point: Mapping[int, object], kinds: Mapping[int, str], key_dims: Mapping[int, int],
                       ordering: Sequence[int], chart: str = "gtsam",
                       directions: Sequence[str] = ("translation", "rotation")) -> dict[str, np.ndarray]:
    """Analytic nullspace columns at ``point`` (key -> 4x4 pose / 3-vector / 6-vector) in ``chart``.

    ``directions`` from ``translation`` (3), ``rotation`` (3, about the world axes), ``yaw``
    (1, about gravity ``e_z``) and ``scale`` (1); formulas in the module docstring
    (Dong-Si & Mourikis eq. 37, Chen et al. eq. 71, both charts).
    """
    if chart not in CHARTS:
        raise ValueError(f"chart must be one of {CHARTS}, got {chart!r}")
    D = sum(int(key_dims[k]) for k in ordering)
    out = {}
    for name in directions:
        if name == "translation":
            axes = np.eye(3)
        elif name == "rotation":
            axes = np.eye(3)
        elif name == "yaw":
            axes = np.array([[0.0], [0.0], [1.0]])
        elif name == "scale":
            axes = None
        else:
            raise ValueError(f"unknown nullspace direction {name!r}")
        k = 1 if axes is None else axes.shape[1]
        N = np.zeros((D, k))
        off = 0
        for key in ordering:
            kind, d, x = kinds[key], int(key_dims[key]), point[key]
            blk = N[off:off + d]
            if kind == POSE:
                R, t = x[:3, :3], x[:3, 3]
                if name == "translation":
                    blk[3:] = axes if chart == "world" else R.T @ axes
                elif name in ("rotation", "yaw"):
                    blk[:3] = R.T @ axes
                    at = -skew(t) @ axes             # a x t
                    blk[3:] = at if chart == "world" else R.T @ at
                else:
                    blk[3:, 0] = t if chart == "world" else R.T @ t
            elif kind in (POINT, VELOCITY):
                x = np.asarray(x, dtype=float)
                if name == "translation":
                    if kind == POINT:
                        blk[:] = axes
                elif name in ("rotation", "yaw"):
                    blk[:] = -skew(x) @ axes         # a x p, a x v
                else:
                    blk[:, 0] = x
            elif kind != BIAS:
                raise ValueError(f"unknown state kind {kind!r}")
            off += d
        out[name] = N
    return out
