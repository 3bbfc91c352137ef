"""Global retrievers by name (plug-ins: entry-point group ``nocvl.retrievers``, or
``--retrieval package.module:factory``)."""

from ..registry import Registry

RETRIEVERS = Registry(
    kind="retrieval",
    builtin={
        "vlad": "nocvl.retrieval.vlad:VladRetriever",
    },
    entry_point_group="nocvl.retrievers",
)
