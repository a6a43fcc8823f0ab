"""A short seeded VO Monte-Carlo: STANDARD is far less consistent than FEJ (Dong-Si & Mourikis Sec. 3-5).

The window is shortened to 8 poses so that landmarks in the marginal prior are still observed
(and re-linearized) after marginalization within a 20 s run; with the paper's 40-pose window the
stereo tracks (at most 6 frames) end long before their first observer leaves, and the effect needs
minutes to build up (see the closing note of issue 2 and `fejgraph vo --window`).
"""
from __future__ import annotations

import numpy as np

from fejgraph.metrics import summarize_runs
from sims.vo_experiment import vo_task


def test_standard_nees_far_above_fej_on_a_short_seeded_run():
    out = vo_task(0, 0, 0, camera="stereo", duration_s=20.0, variants=["fej", "standard"], window=8)
    for name, rec in out.items():
        assert not hasattr(rec, "traceback"), f"{name} failed: {getattr(rec, 'error', rec)}"
    fej = summarize_runs([out["fej"]])
    std = summarize_runs([out["standard"]])
    assert np.isfinite(fej["anees"]) and fej["anees"] < 15.0
    assert std["anees"] > 5.0 * fej["anees"], (fej["anees"], std["anees"])
    # the orientation is what STANDARD wrongly believes observable
    assert std["anees_rot"] > 5.0 * fej["anees_rot"]
