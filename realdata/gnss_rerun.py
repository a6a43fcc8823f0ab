"""A finished GNSS/INS run on the rerun viewer (``fejgraph gnss --save FILE.rrd``; extra ``viz``).

Time lines ``step`` (update index) and ``t`` (seconds). Entities (``<v>`` the variant)::

    world/gps/used                  GPS fixes the smoother used, so far
    world/gps/withheld              withheld fixes (outages), so far
    world/estimate/<v>/trajectory   latest-pose positions so far
    world/estimate/<v>/position     latest position
    world/estimate/<v>/covariance   its 3-sigma ellipsoid (world-frame position covariance)
    metrics/<v>/err_m               distance of the latest position to its fix [m]
    metrics/<v>/nis                 NIS of a withheld fix (3 dof)
    metrics/<v>/update_ms           process time of the update [ms]
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np

from realdata.gnss_kitti import GnssRun

__all__ = ["log_gnss_runs"]


def _ellipsoid(S: np.ndarray, sigma: float):
    from scipy.spatial.transform import Rotation

    w, V = np.linalg.eigh(0.5 * (S + S.T))
    if np.linalg.det(V) < 0:
        V[:, 0] = -V[:, 0]
    return sigma * np.sqrt(np.clip(w, 0.0, None)), Rotation.from_matrix(V).as_quat()


def log_gnss_runs(save: str | Path, runs: Mapping[str, GnssRun], sigma: float = 3.0) -> int:
    """Write every run of ``runs`` into one ``.rrd`` recording at ``save``; returns the steps logged."""
    from fejgraph.viz.plots import variant_style
    from fejgraph.viz.viewer import hex_to_rgb, open_recording, require_rerun

    rr = require_rerun()
    rec = open_recording(save=save, application_id="fejgraph-gnss")
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    runs = {k: r for k, r in runs.items() if r.t.size}
    ref = max(runs.values(), key=lambda r: r.t.size) if runs else None
    colors = {name: hex_to_rgb(variant_style(name, i)["color"]) for i, name in enumerate(runs)}
    for name, col in colors.items():
        for m in ("err_m", "nis", "update_ms"):
            rec.log(f"metrics/{name}/{m}", rr.SeriesLines(colors=[col], names=[f"{name} {m}"]), static=True)
    steps = 0
    if ref is not None:
        for k in range(ref.t.size):
            rec.set_time("step", sequence=k)
            rec.set_time("t", duration=float(ref.t[k]))
            used, held = ref.z[:k + 1][ref.used[:k + 1]], ref.z[:k + 1][ref.withheld[:k + 1]]
            rec.log("world/gps/used", rr.Points3D(used.reshape(-1, 3), colors=[(120, 120, 120)], radii=0.3))
            rec.log("world/gps/withheld", rr.Points3D(held.reshape(-1, 3), colors=[(220, 40, 40)], radii=0.4))
            steps += 1
    for name, r in runs.items():
        col, base = colors[name], f"world/estimate/{name}"
        for k in range(r.t.size):
            rec.set_time("step", sequence=k)
            rec.set_time("t", duration=float(r.t[k]))
            rec.log(f"{base}/trajectory", rr.LineStrips3D([r.p[:k + 1]], colors=[col], radii=0.2))
            rec.log(f"{base}/position", rr.Points3D([r.p[k]], colors=[col], radii=0.5))
            if np.all(np.isfinite(r.P_pos[k])):
                h, q = _ellipsoid(r.P_pos[k], sigma)
                rec.log(f"{base}/covariance", rr.Ellipsoids3D(centers=[r.p[k]], half_sizes=[h], quaternions=[q],
                                                              colors=[col], fill_mode="majorwireframe"))
            rec.log(f"metrics/{name}/err_m", rr.Scalars(float(r.err_m[k])))
            rec.log(f"metrics/{name}/update_ms", rr.Scalars(float(r.update_cpu_ms[k])))
            if r.withheld[k] and np.isfinite(r.nis[k]):
                rec.log(f"metrics/{name}/nis", rr.Scalars(float(r.nis[k])))
    rec.flush()
    rec.disconnect()
    return steps
