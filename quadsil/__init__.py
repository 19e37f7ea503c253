"""The product shell: the `quadsil` command, the vehicle launcher, the Zenoh router host, JIT warm-up, the demo."""

from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as _distribution_version

try:  # the one version source is pyproject.toml's [project] version, read back from the installed metadata
    __version__ = _distribution_version("quadsil")
except PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0+unknown"
