"""Per-frame ego-motion estimators and the stages they share.

Stage modules (they import no estimator):

- :mod:`~radar_odom.egomotion.base`: results (:class:`~radar_odom.egomotion.base.EgoMotion`),
  the estimator interface and the registry by name;
- :mod:`~radar_odom.egomotion.cells`: the cell measurement the estimators share (detection,
  sub-bin range and Doppler, angles, geometry referred to the origin);
- :mod:`~radar_odom.egomotion.pointcloud`: point clouds from the cells, and their Doppler fit;
- :mod:`~radar_odom.egomotion.robust`: robust linear fits, the RANSAC Doppler fit among them;
- :mod:`~radar_odom.egomotion.translation` and :mod:`~radar_odom.egomotion.rotation`: the
  phase-difference translation and the rotation models;
- :mod:`~radar_odom.egomotion.yuan_config`: the proposed estimator's settings.

Estimator modules (each imports stage modules only, never another estimator):
:mod:`~radar_odom.egomotion.yuan` (``yuan``, ``yuan-pattern-search``, ``yuan-paper``),
:mod:`~radar_odom.egomotion.kellner` (``kellner``, ``kellner-2d``),
:mod:`~radar_odom.egomotion.modified_doa` (``modified-doa``) and
:mod:`~radar_odom.egomotion.ndt` (``ndt``). Importing this package imports every estimator
module, so :data:`~radar_odom.egomotion.base.ESTIMATORS` lists all built-in estimators.
"""

from radar_odom.egomotion import kellner, modified_doa, ndt, yuan  # noqa: F401  (they register themselves)
