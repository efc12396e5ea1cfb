"""Recorded radar data sets as one stream of time-stamped scans (docs/real_recordings.md).

A *scan* is what one radar reports for one measurement cycle: its detections (range, azimuth,
radial velocity, optionally elevation), the time, which radar made it and where that radar is
mounted on the vehicle. Every loader here turns its recording into scans in time order, so
that one odometry pipeline (:mod:`radar_odom.planar_odometry`) runs on all of them, in the way
kiss-icp's dataloaders feed one pipeline from many data sets.

* :func:`open_dataset` opens a path and picks the loader from what it finds there.
* :class:`RadarScenesDataset`: a RadarScenes sequence folder (its recorded detections of all
  four radars; labels are never used) with the car's odometry as ground truth.
* :class:`~radar_odom.datasets.rosbag.RosbagDataset`: ROS 1 / ROS 2 bags of
  ``sensor_msgs/PointCloud2`` radar topics with a radial-velocity field, each topic's mounting
  given (read with ``rosbags``, an optional dependency).

Conventions: the vehicle frame has x forward, y left, z up, origin at the reference point of
the data set (RadarScenes: the rear axle); a sensor's azimuth is 0 at its boresight and
counter-clockwise; the radial velocity is positive for a receding target (the range rate).
Times are seconds from the recording's own origin.
"""

from __future__ import annotations

from radar_odom.datasets.base import (
    Dataset,
    GroundTruth,
    Mounting,
    Scan,
    open_dataset,
    read_tum_reference,
)
from radar_odom.datasets.radarscenes import RadarScenesDataset

__all__ = ["Dataset", "GroundTruth", "Mounting", "RadarScenesDataset", "Scan", "open_dataset", "read_tum_reference"]
