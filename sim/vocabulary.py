"""The object vocabulary: categories and colour names (one source for both; never rename a category).

Every object in a scene has a unique ``name`` (``bowl``, ``bottle_2``), a ``category`` from
:data:`CATEGORIES`, a colour name from :data:`COLORS`, and a pose. Categories are only ever
added, never renamed.
"""

from __future__ import annotations

CATEGORIES: tuple[str, ...] = (
    # The project's fixed list.
    "bowl", "pan", "bottle", "mug", "box", "kettle", "phone", "laptop", "tape", "drawer",
    "brush", "cube", "button", "bin", "plate", "can", "cup", "block",
    # Added for tasks: the reach target of RLBench's reach_target; small spheres poured
    # by the pour task (not addressable objects, listed so their ids have a category).
    "sphere", "table", "mesh",
)

# Colour name -> RGBA in [0, 1].
COLORS: dict[str, tuple[float, float, float, float]] = {
    "red": (0.85, 0.12, 0.10, 1.0),
    "green": (0.15, 0.65, 0.20, 1.0),
    "blue": (0.12, 0.30, 0.85, 1.0),
    "yellow": (0.95, 0.85, 0.10, 1.0),
    "orange": (0.95, 0.50, 0.08, 1.0),
    "purple": (0.55, 0.20, 0.70, 1.0),
    "pink": (0.95, 0.55, 0.70, 1.0),
    "white": (0.92, 0.92, 0.92, 1.0),
    "black": (0.08, 0.08, 0.08, 1.0),
    "gray": (0.50, 0.50, 0.52, 1.0),
    "brown": (0.50, 0.30, 0.15, 1.0),
    "silver": (0.75, 0.76, 0.78, 1.0),
    "cyan": (0.10, 0.75, 0.80, 1.0),
}


def check_category(category: str) -> str:
    if category not in CATEGORIES:
        raise ValueError(f"unknown category {category!r}; categories: {', '.join(CATEGORIES)}")
    return category


def check_color(color: str) -> str:
    if color not in COLORS:
        raise ValueError(f"unknown colour {color!r}; colours: {', '.join(COLORS)}")
    return color
