"""Short seeded VO runs, stereo and mono: STANDARD is far less consistent than FEJ (Dong-Si & Mourikis Sec. 3-5).

The window is shortened to 8 poses so that landmarks in the marginal prior are still observed
(and re-linearized) after marginalization within a 20 s run; with the paper's 40-pose window the
stereo tracks (at most 6 frames) end long before their first observer leaves, and the effect needs
minutes to build up (see docs/results.md and `fejgraph vo --window`).
"""
from __future__ import annotations

import numpy as np

from fejgraph.metrics import summarize_runs
from sims.vo_experiment import vo_task


def test_standard_nees_far_above_fej_on_a_short_seeded_run():
    # 30 s: at 20 s STANDARD's inconsistency is still building up (ANEES 4.9x FEJ's with the studies'
    # Marquardt damping, 3.1x in orientation; 15x and 16x at 30 s)
    out = vo_task(0, 0, 0, camera="stereo", duration_s=30.0, variants=["fej", "standard"], window=8)
    for name, rec in out.items():
        assert not hasattr(rec, "traceback"), f"{name} failed: {getattr(rec, 'error', rec)}"
    fej = summarize_runs([out["fej"]])
    std = summarize_runs([out["standard"]])
    assert np.isfinite(fej["anees"]) and fej["anees"] < 15.0
    assert std["anees"] > 5.0 * fej["anees"], (fej["anees"], std["anees"])
    # the orientation is what STANDARD wrongly believes observable
    assert std["anees_rot"] > 5.0 * fej["anees_rot"]


def test_mono_fej_matches_batch_and_standard_is_overconfident():
    # monocular: gauge and scale fixed by priors on the first two poses; window 10 so that
    # marginalized poses share tracks with the active ones within a 10 s run
    out = vo_task(0, 0, 0, camera="mono", duration_s=10.0, variants=["batch", "fej", "standard"], window=10)
    for name, rec in out.items():
        assert not hasattr(rec, "traceback"), f"{name} failed: {getattr(rec, 'error', rec)}"
    batch, fej, std = (summarize_runs([out[v]]) for v in ("batch", "fej", "standard"))
    assert np.isfinite(fej["anees"]) and fej["anees"] < 2.0 * batch["anees"]
    assert fej["rmse_pos_m"] < 1.2 * batch["rmse_pos_m"]
    assert std["anees"] > 10.0 * fej["anees"], (fej["anees"], std["anees"])
    assert std["rmse_pos_m"] > 1.5 * fej["rmse_pos_m"]
