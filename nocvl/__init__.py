"""nocvl: hierarchical visual localization benchmarks at night.

The data flow is the architecture: dataset → global descriptors → pairs → local
features → matches → poses → metrics → tables. Each step is a module that reads and
writes a documented, hloc-compatible file (see ``nocvl.io``).
"""

__version__ = "0.1.0"
