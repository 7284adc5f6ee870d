"""The installed version, from the package metadata (one place: ``pyproject.toml``)."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("idapbc")
except PackageNotFoundError:  # a source tree on sys.path without an install
    __version__ = "0+unknown"
