"""edgegrasp: lightweight detectors and grasp points for robot computers."""

from importlib.metadata import PackageNotFoundError, version as _version

try:
    __version__ = _version("edgegrasp")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+unknown"
