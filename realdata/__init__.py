"""Real-data runs beside the simulations, on the same back ends: KITTI 00 stereo VO (:mod:`.kitti_run`),
EuRoC V1_01 VIO (:mod:`.euroc_run`, front end :mod:`.euroc_vio`), KITTI GNSS/INS (:mod:`.gnss_kitti`),
and their shared evaluation and report plumbing (:mod:`.report`).

The runs take their back ends as a kit (:class:`.kitti_run.BackendKit`, :class:`.euroc_vio.VioBackendKit`);
:mod:`.backends` builds the kits of ``sims``' back ends, which the CLI uses.
"""
