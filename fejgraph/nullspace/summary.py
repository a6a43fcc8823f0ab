"""The nullspace dimension of each estimator on one instance, in both charts (``fejgraph nullspace``)."""
from __future__ import annotations

from fejgraph.nullspace.problem import VARIANTS
from fejgraph.nullspace.rank import DEFAULT_RTOL
from fejgraph.nullspace.scenes import make_problem

__all__ = ["nullspace_summary"]


def nullspace_summary(problem: str, seed: int = 0, rtol: float = DEFAULT_RTOL) -> dict:
    """Nullspace dimension of BATCH, STANDARD and FEJ on ``problem`` in both charts (JSON-ready).

    ``{"batch": d, "standard": d, "fej": d, "world": {...}, "details": {...}}``: GTSAM's Pose3
    chart at the top level, the world chart under ``"world"``; ``details`` holds, per chart and
    variant, rank, nullity, the QR gap and each analytic direction's residual.
    """
    prob = make_problem(problem, seed)
    out, world = {}, {}
    details = {"problem": problem, "seed": seed, "rtol": rtol, "n_states": len(prob.ordering),
               "dim": int(sum(prob.key_dims.values())), "n_measurements": prob.info["n_measurements"],
               "n_marginalized": len(prob.marginalized), "n_blanket": len(prob.blanket),
               "directions": list(prob.directions), "gtsam": {}, "world": {}}
    for chart, dst in (("gtsam", out), ("world", world)):
        for v in VARIANTS:
            rep = prob.report(v, chart, rtol)
            dst[v.value] = rep.nullity
            details[chart][v.value] = rep.as_dict()
    out["world"] = world
    out["details"] = details
    return out
