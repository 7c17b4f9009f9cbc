"""Why each panorama that is not in the model was left out, from the verified pairs of the database.

A mapper can only place a panorama that the verified pairs join to the others; when they split the capture into
unconnected groups (a room seen from the next one only through a doorway, a white room whose pairs all fail
verification) only one group is mapped. Saying which panoramas fell in which case tells the user what to do:
more panoramas between the groups (at doorways), or another matcher or resolution for the weak pairs.
"""

from __future__ import annotations

import os
from collections.abc import Iterable

from .view_graph import components, load_view_graph

NO_PAIR = "no verified pair with any other panorama"
MAPPER = "verified pairs with the model's panoramas, but the mapper did not pose it (its pairs disagree with the model)"


def left_out(database_path: str | os.PathLike, registered: Iterable[str], min_inliers: int = 15) -> dict[str, str]:
    """{name: reason} for every image of the database that is not in ``registered`` (names): it has no verified
    pair (at least ``min_inliers`` inliers, as the mappers read them), or it lies in a group of the verified
    graph that holds no registered panorama, or the mapper turned it away although it has pairs with the model."""
    graph = load_view_graph(database_path, min_inliers)
    registered = set(registered)
    group_of: dict[int, set[int]] = {}
    for group in components(graph):
        for image in group:
            group_of[image] = group
    reasons = {}
    for image, name in sorted(graph.names.items(), key=lambda item: item[1]):
        if name in registered:
            continue
        group = group_of.get(image)
        if group is None:
            reasons[name] = NO_PAIR
        elif any(graph.names[other] in registered for other in group):
            reasons[name] = MAPPER
        else:
            reasons[name] = f"in a group of {len(group)} panoramas that no verified pair joins to the model's"
    return reasons


def summarize_left_out(reasons: dict[str, str]) -> str:
    """One line: how many panoramas were left out for each kind of reason, e.g. "3 in other groups, 1 with no
    verified pair"."""
    groups = sum(r.startswith("in a group") for r in reasons.values())
    parts = [(groups, "in groups that no verified pair joins to the model (panoramas at the doorways may join them)"),
             (sum(r == NO_PAIR for r in reasons.values()), "with no verified pair"),
             (sum(r == MAPPER for r in reasons.values()), "turned away by the mapper")]
    return ", ".join(f"{n} {what}" for n, what in parts if n)
