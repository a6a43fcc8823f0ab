"""Real-data runs beside the simulations, on the same back ends: KITTI 00 stereo VO (:mod:`.kitti_run`,
front end :mod:`.kitti_frontend`), EuRoC V1_01 VIO (:mod:`.euroc_run`, front end :mod:`.euroc_vio`),
KITTI GNSS/INS (:mod:`.gnss_kitti`), and their shared evaluation and report plumbing (:mod:`.report`).

The runs drive the back ends of :mod:`fejgraph.backends` (:func:`.kitti_run.kitti_backend`,
:func:`.euroc_vio.vio_backend`), as the simulations do. The public names below are re-exported here
(imported from their modules on first use)::

    from realdata import kitti_front_end, run_kitti
"""
from fejgraph._exports import lazy_exports

_EXPORTS = {
    # KITTI 00 stereo VO
    "KittiFrontEndParams": "realdata.kitti_frontend",
    "kitti_backend": "realdata.kitti_run",
    "kitti_front_end": "realdata.kitti_frontend",
    "run_kitti_variant": "realdata.kitti_run",
    "run_kitti": "realdata.kitti_run",
    "format_kitti_table": "realdata.kitti_run",
    # EuRoC V1_01 VIO
    "VariantOutput": "realdata.euroc_run",
    "VariantNotAvailable": "realdata.euroc_run",
    "register_euroc_variant": "realdata.euroc_run",
    "run_euroc": "realdata.euroc_run",
    "format_euroc_table": "realdata.euroc_run",
    "EurocVioParams": "realdata.euroc_vio",
    "vio_backend": "realdata.euroc_vio",
    "run_vio": "realdata.euroc_vio",
    # KITTI GNSS/INS
    "GnssConfig": "realdata.gnss_kitti",
    "GnssRun": "realdata.gnss_kitti",
    "gnss_outages": "realdata.gnss_kitti",
    "run_gnss_variant": "realdata.gnss_kitti",
    "build_summary": "realdata.gnss_report",
    "format_gnss_table": "realdata.gnss_report",
    "write_gnss_report": "realdata.gnss_report",
    # evaluation
    "evaluate_trajectory": "realdata.report",
}
__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
