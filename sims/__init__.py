"""Simulators, their drivers over the back ends of :mod:`fejgraph.backends`, Monte-Carlo runner and experiment configs.

The public names below are re-exported here (imported from their modules on first use)::

    from sims import VoRoomConfig, build_vo_room, run_vo, run_vo_study
"""
from fejgraph._exports import lazy_exports

_EXPORTS = {
    # simulators
    "SplineTrajectory": "sims.trajectory",
    "FrameObservations": "sims.frames",
    "VoRoomConfig": "sims.vo_room",
    "VoDataset": "sims.vo_room",
    "build_vo_room": "sims.vo_room",
    "VinsSimConfig": "sims.vins",
    "VinsDataset": "sims.vins",
    "build_vins_sim": "sims.vins",
    # drivers
    "FrontEndParams": "sims.vo_run",
    "run_vo": "sims.vo_run",
    "VinsFrontEndParams": "sims.vins_run",
    "run_vins": "sims.vins_run",
    # studies
    "VoStudyConfig": "sims.vo_experiment",
    "run_vo_study": "sims.vo_experiment",
    "write_vo_report": "sims.vo_report",
    "format_table": "sims.vo_report",
    "VinsStudyConfig": "sims.vins_experiment",
    "run_vins_study": "sims.vins_experiment",
    "write_vins_report": "sims.vins_report",
    "format_table1": "sims.vins_report",
    "run_seeds": "sims.montecarlo",
}
__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
