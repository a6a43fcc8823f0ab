"""File I/O of fejgraph: trajectories (TUM, EuRoC CSV, KITTI), the data sets shipped in the gtsam wheel
(EqVIO's EuRoC CSV, KITTI stereo VO, KITTI IMU/GPS), and
results folders (:mod:`fejgraph.io.results`: atomic writers, validated readers).

Every reader raises :class:`fejgraph.errors.DataFormatError` naming file, line
and field for a malformed file.
"""
from fejgraph.io.eqvio_csv import (
    EqvioDataset,
    FeatureFrame,
    ImuSamples,
    PinholeIntrinsics,
    eqvio_example_path,
    read_eqvio_csv,
)
from fejgraph.io.kitti_gnss import KittiGnssData, kitti_example_records, load_kitti_gnss
from fejgraph.io.kitti_vo import (
    KittiVoData,
    StereoCalibration,
    StereoObservations,
    kitti_vo_example_paths,
    read_kitti_vo,
    read_kitti_vo_calibration,
    read_kitti_vo_factors,
    read_kitti_vo_poses,
)
from fejgraph.io.trajectory import (
    Trajectory,
    read_euroc_csv,
    read_kitti_poses,
    read_tum,
    write_euroc_csv,
    write_kitti_poses,
    write_tum,
)

__all__ = [
    "EqvioDataset",
    "FeatureFrame",
    "ImuSamples",
    "KittiGnssData",
    "KittiVoData",
    "PinholeIntrinsics",
    "StereoCalibration",
    "StereoObservations",
    "Trajectory",
    "eqvio_example_path",
    "kitti_example_records",
    "kitti_vo_example_paths",
    "load_kitti_gnss",
    "read_eqvio_csv",
    "read_euroc_csv",
    "read_kitti_poses",
    "read_kitti_vo",
    "read_kitti_vo_calibration",
    "read_kitti_vo_factors",
    "read_kitti_vo_poses",
    "read_tum",
    "write_euroc_csv",
    "write_kitti_poses",
    "write_tum",
]
