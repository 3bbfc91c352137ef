"""Matchers by name (plug-ins: entry-point group ``nocvl.matchers``)."""

from ..registry import Registry

MATCHERS = Registry(
    kind="matcher",
    builtin={
        "mnn": "nocvl.matching.mnn:MutualNNMatcher",
        "lightglue": "nocvl.matching.lightglue:LightGlueMatcher",
        "adalam": "nocvl.matching.adalam:AdalamMatcher",
    },
    entry_point_group="nocvl.matchers",
)
