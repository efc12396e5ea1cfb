"""The project's exceptions: one root, a few kinds.

Every error that the library raises on purpose derives from :class:`RadarOdomError`,
so a caller can catch all of them at once, and the command line turns them into one
line and a non-zero exit.
"""

from __future__ import annotations

__all__ = ["RadarOdomError", "ConfigError", "DataFormatError", "EstimationError", "OutputError"]


class RadarOdomError(Exception):
    """Root of every error raised on purpose by radar_odom."""


class ConfigError(RadarOdomError, ValueError):
    """A configuration or argument value is impossible; the message names the field."""


class DataFormatError(RadarOdomError, ValueError):
    """A file or array does not have the layout expected; the message names the file and field."""


class EstimationError(RadarOdomError):
    """An estimator was asked for something it cannot do with the data it was given."""


class OutputError(RadarOdomError, OSError):
    """A file could not be written (missing folder, disk full, file-size limit, permissions);
    the message names the file. The file it would have replaced is left as it was
    (see :mod:`radar_odom.atomic`)."""
