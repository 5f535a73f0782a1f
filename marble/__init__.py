"""marble: distributed real-time impedance control for robot manipulators over Eclipse Zenoh (Hogan 1985, Part III).

Three floors: the library (``marble.core`` the math, ``marble.messages`` the wire contract, ``marble.runtime`` the
bus seam, ``marble.scenarios``), the services (``marble.services.<name>``, one package each) and the tools
(``marble.tools``, the ``marble`` command). ``tests/test_architecture.py`` keeps imports from running up a floor.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("marble")
except PackageNotFoundError:  # run from a source tree that was never installed
    __version__ = "0+unknown"
