"""The six environment families of the paper's Table datasets, each a world generator seeded by
an integer: ``make_world("LC", 3)`` always builds the same cave."""

from __future__ import annotations

from collections.abc import Callable

from riskcvar.sim.environments.cave import limestone_cave
from riskcvar.sim.environments.lavatube import lava_tube_a, lava_tube_b
from riskcvar.sim.environments.mine import limestone_mine
from riskcvar.sim.environments.subway import atrium, office
from riskcvar.sim.world import World

#: id -> (paper name, generator), in the paper's order.
ENVIRONMENTS: dict[str, tuple[str, Callable[[int], World]]] = {
    "SA": ("Subway Atrium", atrium),
    "SO": ("Subway Office", office),
    "LM": ("Limestone Mine", limestone_mine),
    "LC": ("Limestone Cave", limestone_cave),
    "TA": ("Lava Tube A", lava_tube_a),
    "TB": ("Lava Tube B", lava_tube_b),
}


def make_world(env: str, seed: int) -> World:
    """The world ``seed`` of environment family ``env`` (one of ``ENVIRONMENTS``)."""
    if env not in ENVIRONMENTS:
        raise ValueError(f"unknown environment {env!r}; expected one of {list(ENVIRONMENTS)}")
    return ENVIRONMENTS[env][1](int(seed))


__all__ = ["ENVIRONMENTS", "make_world"]
