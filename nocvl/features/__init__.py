"""Local feature extractors by name (plug-ins: entry-point group ``nocvl.features``)."""

from ..registry import Registry

EXTRACTORS = Registry(
    kind="features",
    builtin={
        "sift": "nocvl.features.sift:SiftExtractor",
    },
    entry_point_group="nocvl.features",
)
