"""Real-data runs: KITTI 00 stereo VO (:mod:`.kitti_run`), EuRoC V1_01 VIO (:mod:`.euroc_run`) and
their shared evaluation and report plumbing (:mod:`.report`).

A top layer like the CLI, but it does not import ``sims``: the estimator back ends and the
measurement records they consume are handed in by the caller (``fejgraph.cli.kitti`` wires the
ones of ``sims``), and EuRoC variants plug in through :func:`.euroc_run.register_euroc_variant`.
"""
