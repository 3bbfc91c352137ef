"""Matchers by name (plug-ins: entry-point group ``nocvl.matchers``)."""

from ..registry import Registry

MATCHERS = Registry(
    kind="matcher",
    builtin={
        "mnn": "nocvl.matching.mnn:MutualNNMatcher",
    },
    entry_point_group="nocvl.matchers",
)
