"""Partial divide-and-conquer (NocPlace's "OD" setting): which queries are night.

Night queries are encoded by the night model (``--retrieval``), day queries and the
database by the day model (``--db-retrieval``), so the database is encoded once and
reused. Each query is routed by the best evidence available, in this order:

1. ``dataset``: the dataset's own condition label (Aachen's day/night lists, RobotCar
   Seasons conditions — ``night`` and ``night-rain`` are night, ``dawn``, ``dusk``,
   ``sun``, ``overcast-*``, … are day — or the synthetic metadata);
2. ``sun``: capture time plus latitude/longitude → the sun's geometric elevation; night
   below −6° (after civil twilight), see :mod:`nocvl.retrieval.sun`;
3. ``brightness``: mean luma Y′ (ITU-R BT.601, as OpenCV's grayscale) on [0, 1] below
   0.25. On the shared reference photos the day images measure 0.43–0.65 and the night
   photo of the Sacré-Cœur 0.13, so 0.25 sits well between them.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from ..errors import ConfigError
from ..images import iter_images
from .sun import CIVIL_TWILIGHT, parse_utc, solar_elevation

logger = logging.getLogger(__name__)

BRIGHTNESS_THRESHOLD = 0.25
NIGHT_CONDITIONS = frozenset({"night", "night-rain"})
DAY_CONDITIONS = frozenset(
    {
        "day",
        "dawn",
        "dusk",
        "sunset",
        "sun",
        "sunny",
        "rain",
        "snow",
        "cloudy",
        "overcast",
        "overcast-summer",
        "overcast-winter",
        "overcast-reference",
    }
)


class Routable(Protocol):
    """What routing reads of a query: :class:`nocvl.datasets.base.Query` has it, so this
    module needs nothing of the datasets (read-only properties: that ``Query`` is frozen)."""

    @property
    def name(self) -> str: ...

    @property
    def condition(self) -> str: ...

    @property
    def capture_time(self) -> str | None: ...

    @property
    def latitude(self) -> float | None: ...

    @property
    def longitude(self) -> float | None: ...


@dataclass(frozen=True)
class Route:
    """Where one query goes and why."""

    is_night: bool
    source: str  # "dataset" | "sun" | "brightness"
    detail: str  # e.g. "sun elevation -23.4°"


def route_from_condition(condition: str) -> Route | None:
    key = condition.strip().lower().replace("_", "-").replace(" ", "-")
    if key in NIGHT_CONDITIONS:
        return Route(True, "dataset", f"condition '{condition}'")
    if key in DAY_CONDITIONS:
        return Route(False, "dataset", f"condition '{condition}'")
    return None


def route_from_sun(query: Routable) -> Route | None:
    if query.capture_time is None or query.latitude is None or query.longitude is None:
        return None
    try:
        moment = parse_utc(query.capture_time)
    except ConfigError as error:
        raise ConfigError(f"query {query.name}: {error} (in the dataset's query metadata)") from None
    elevation = solar_elevation(moment, query.latitude, query.longitude)
    return Route(
        elevation < CIVIL_TWILIGHT,
        "sun",
        f"sun elevation {elevation:.1f}° at {moment:%Y-%m-%dT%H:%M:%SZ} "
        f"({query.latitude:.3f}, {query.longitude:.3f})",
    )


def mean_luma(image: np.ndarray) -> float:
    """Mean of a grayscale uint8 image on [0, 1]."""
    return float(image.mean()) / 255.0


def route_queries(
    queries: Sequence[Routable], image_root: Path, brightness_threshold: float = BRIGHTNESS_THRESHOLD
) -> dict[str, Route]:
    """Query name → :class:`Route`, by dataset condition, else sun elevation, else brightness."""
    routes: dict[str, Route] = {}
    unresolved: list[str] = []
    for query in queries:
        route = route_from_condition(query.condition) or route_from_sun(query)
        if route is None:
            unresolved.append(query.name)
        else:
            routes[query.name] = route
    for name, image in iter_images(Path(image_root), unresolved, grayscale=True):
        luma = mean_luma(image)
        relation = "<" if luma < brightness_threshold else ">="
        routes[name] = Route(
            luma < brightness_threshold,
            "brightness",
            f"mean luma {luma:.3f} {relation} {brightness_threshold}",
        )
    routes = {query.name: routes[query.name] for query in queries}
    for name, route in routes.items():
        logger.debug(
            "%s → %s (%s: %s)", name, "night" if route.is_night else "day", route.source, route.detail
        )
    logger.info(
        "PDC routing: %s", ", ".join(f"{count} {key}" for key, count in sorted(summary(routes).items()))
    )
    return routes


def summary(routes: dict[str, Route]) -> dict[str, int]:
    """Counts per outcome and source, e.g. ``{"night by dataset": 98, "day by sun": 3}``."""
    return dict(Counter(f"{'night' if r.is_night else 'day'} by {r.source}" for r in routes.values()))


def split_routes(routes: dict[str, Route]) -> tuple[list[str], list[str]]:
    """(night query names, day query names), each in the routes' order."""
    night = [name for name, route in routes.items() if route.is_night]
    return night, [name for name, route in routes.items() if not route.is_night]
