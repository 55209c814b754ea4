"""tennislab: physically simulated tennis players learned from broadcast video."""

from importlib.metadata import PackageNotFoundError, version as _version

try:
    __version__ = _version("tennislab")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+source"
