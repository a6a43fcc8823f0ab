"""How old and how far off the first estimates are on EuRoC V1_01 (the ``fejgraph euroc`` VIO front door).

For every clone (pose and velocity) records: the frame at which it first entered the Markov blanket
of a marginalization (for FEJ: where its first estimate is taken; for STANDARD / FIXED the same
moment, for comparison), its value then, and its *final* value (just before it is itself
marginalized, after that step's optimization). Prints, per variant/policy/window: the age of the
clone at that moment (frames since it was created), the distance first-vs-final (position [m],
rotation [deg], velocity [m/s]) and both against the ground truth after one position+yaw alignment
of the online estimates; ``--out`` also keeps the per-clone rows and the online positions. Usage::

    python bench/euroc_first_estimates.py --runs fej/marg/10 standard/marg/10 fej/marg/20 --out results/first_estimates.json
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fejgraph.data import path as data_path  # noqa: E402
from fejgraph.io.eqvio_csv import read_eqvio_csv  # noqa: E402
from fejgraph.io.results import write_json  # noqa: E402
from fejgraph.io.trajectory import read_tum  # noqa: E402
from realdata.euroc_vio import EurocVioParams, run_vio, vio_backend  # noqa: E402
from fejgraph.trajectory_metrics import align_pos_yaw, associate  # noqa: E402

GT = data_path("euroc-v1_01-gt")


def instrumented_run(data, variant, policy, window):
    p = EurocVioParams(window=window)
    sigma = p.sigma_px / np.array([data.intrinsics.fx, data.intrinsics.fy])
    be = vio_backend(variant, policy, np.asarray(data.T_imu_cam, float), sigma, p.window, p.clones)
    sm = be.smoother
    clone_of: dict[int, int] = {}      # pose / vel key -> frame index
    first: dict[int, tuple[int, np.ndarray]] = {}
    final: dict[int, np.ndarray] = {}
    fe_check: list[float] = []
    step_k = [0]
    orig_step, orig_marg = be.step, sm._marginalize

    def step(k, keys, guess, new_lms, meas):
        step_k[0] = k
        clone_of[int(keys.pose)], clone_of[int(keys.vel)] = k, k
        return orig_step(k, keys, guess, new_lms, meas)

    def marg(keys_M):
        for km in keys_M:
            if int(km) in clone_of:
                final[int(km)] = sm.state.value(int(km))
        res = orig_marg(keys_M)
        for kr in res.keys_R:
            if kr in clone_of and kr not in first:
                first[kr] = (step_k[0], sm.state.value(kr))
                fe = sm.state.first_estimate(kr) if sm.fej else None
                if fe is not None:
                    fe_check.append(float(np.abs(fe - first[kr][1]).max()))
        return res

    be.step, sm._marginalize = step, marg
    r = run_vio(data, be, p)
    return r, clone_of, first, final, fe_check


def analyse(data, gt, variant, policy, window):
    r, clone_of, first, final, fe_check = instrumented_run(data, variant, policy, window)
    t = r.t
    ia, ib = associate(t, gt.stamps)
    R_a, t_a = align_pos_yaw(r.T[ia, :3, 3], gt.positions[ib])   # online estimates -> ground truth
    gt_at = dict(zip(ia.tolist(), ib.tolist()))
    rows = {"pose": [], "vel": []}
    for key, (k_fe, v_fe) in first.items():
        if key not in final:
            continue
        k = clone_of[key]
        v_fin = final[key]
        if v_fe.shape == (4, 4):
            dpos = float(np.linalg.norm(v_fe[:3, 3] - v_fin[:3, 3]))
            drot = float(np.degrees(Rotation.from_matrix(v_fe[:3, :3].T @ v_fin[:3, :3]).magnitude()))
            g = gt_at.get(k)
            e_fe = e_fin = np.nan
            if g is not None:
                e_fe = float(np.linalg.norm(R_a @ v_fe[:3, 3] + t_a - gt.positions[g]))
                e_fin = float(np.linalg.norm(R_a @ v_fin[:3, 3] + t_a - gt.positions[g]))
            rows["pose"].append((k, k_fe - k, dpos, drot, e_fe, e_fin))
        else:
            rows["vel"].append((k, k_fe - k, float(np.linalg.norm(v_fe - v_fin))))
    P = np.array(rows["pose"])
    V = np.array(rows["vel"])
    fly = P[:, 0] * 0.05 > 5.5  # after take-off (the first ~5.5 s are at rest)
    pct = lambda x: {"median": float(np.nanmedian(x)), "p90": float(np.nanpercentile(x, 90)),  # noqa: E731
                     "max": float(np.nanmax(x))}
    out = {"variant": variant, "policy": policy, "window": window, "clones_with_fe": int(len(P)),
           "fe_equals_recorded_max_abs": max(fe_check) if fe_check else None,
           "age_frames": {"hist": {int(a): int(n) for a, n in zip(*np.unique(P[:, 1], return_counts=True))},
                          **pct(P[:, 1])},
           "flying": {"first_vs_final_pos_m": pct(P[fly, 2]), "first_vs_final_rot_deg": pct(P[fly, 3]),
                      "first_vs_final_vel_mps": pct(V[V[:, 0] * 0.05 > 5.5, 2]),
                      "first_err_to_gt_m": pct(P[fly, 4]), "final_err_to_gt_m": pct(P[fly, 5])},
           "online_ate_pos_yaw_m": float(np.sqrt(np.mean(np.sum(
               (r.T[ia, :3, 3] @ R_a.T + t_a - gt.positions[ib]) ** 2, axis=1)))),
           "cpu_s": r.cpu_s,
           "rows_pose": P.tolist(), "rows_vel": V.tolist(),   # (frame, age, dpos, drot, err_first, err_final), (frame, age, dvel)
           "t": (t - t[0]).tolist(), "online_positions": r.T[:, :3, 3].tolist()}
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", nargs="+", default=["fej/marg/10", "standard/marg/10", "fej/marg/20",
                                                   "standard/marg/20"])
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args(argv)
    data, gt = read_eqvio_csv(max_duration=a.duration), read_tum(GT)
    res = []
    for spec in a.runs:
        v, pol, w = spec.split("/")
        o = analyse(data, gt, v, pol, int(w))
        res.append(o)
        f = o["flying"]
        print(f"{spec}: ATE {o['online_ate_pos_yaw_m']:.4f} m; age at first estimate [frames] median "
              f"{o['age_frames']['median']:.0f} p90 {o['age_frames']['p90']:.0f}; first-vs-final pos median "
              f"{f['first_vs_final_pos_m']['median']:.4f} p90 {f['first_vs_final_pos_m']['p90']:.4f} m, rot median "
              f"{f['first_vs_final_rot_deg']['median']:.3f} p90 {f['first_vs_final_rot_deg']['p90']:.3f} deg, vel "
              f"median {f['first_vs_final_vel_mps']['median']:.4f} m/s; err to GT first {f['first_err_to_gt_m']['median']:.4f}"
              f" final {f['final_err_to_gt_m']['median']:.4f} m (median)", flush=True)
    if a.out:
        write_json(a.out, res)


if __name__ == "__main__":
    main()
