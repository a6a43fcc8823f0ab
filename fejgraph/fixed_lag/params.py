"""The drop-in's ``params``: GTSAM's smoother parameters mapped onto the core's LM settings."""
from __future__ import annotations

import gtsam

from fejgraph.engine.lm import LMSettings

__all__ = ["lm_settings"]


def lm_settings(params) -> tuple[LMSettings, object]:
    """(the core's settings, what ``params()`` returns) from the constructor's ``params``.

    ``None``: GTSAM's ``LevenbergMarquardtParams()``; ``gtsam.LevenbergMarquardtParams``: its
    fields (:meth:`~fejgraph.engine.lm.LMSettings.from_gtsam`); an :class:`~fejgraph.engine.lm.LMSettings`
    as it is; ``gtsam.ISAM2Params`` (the incremental smoother's signature): the core uses GTSAM's LM defaults.
    """
    if params is None:
        p = gtsam.LevenbergMarquardtParams()
        return LMSettings.from_gtsam(p), p
    if isinstance(params, gtsam.LevenbergMarquardtParams):
        return LMSettings.from_gtsam(params), params
    if isinstance(params, LMSettings):
        return params, params.to_gtsam()
    if isinstance(params, gtsam.ISAM2Params):
        return LMSettings(), params
    raise TypeError(f"params must be gtsam.LevenbergMarquardtParams, gtsam.ISAM2Params or fejgraph.engine.LMSettings, "
                    f"got {type(params).__name__}")
