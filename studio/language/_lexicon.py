"""Word tables of the offline parser: cues, modifiers, function words, category glosses.

Meaning (which object, which skill) comes from sentence embeddings; these closed-class
tables only tell the parser how a sentence is built: which words open an obstacle clause,
which pick one object out of several (colour, side, order), and which are grammar.
Spatial words follow docs/design.md's world frame: "left" is larger y, "front"/"far" larger x,
"back"/"near" smaller x, "nearest" closest to the robot base.
"""

from __future__ import annotations

# Obstacle cues that open a clause whose objects are obstacles ("avoid the kettle and
# the box"). Longest first when matched; each cue is a tuple of words.
OBSTACLE_CUES: tuple[tuple[str, ...], ...] = tuple(
    tuple(cue.split())
    for cue in (
        "avoid", "avoiding", "avoids", "dodge", "dodging", "evade", "evading", "bypass",
        "keep away from", "keeping away from", "stay away from", "staying away from",
        "keep clear of", "keeping clear of", "stay clear of", "staying clear of",
        "steer clear of", "steering clear of", "keep your distance from",
        "keep a distance from", "keep a safe distance from", "maintain distance from",
        "away from", "clear of", "go around", "going around", "move around", "steer around",
        "without touching", "without hitting", "without bumping", "without bumping into",
        "without knocking", "without knocking over", "without knocking into",
        "without disturbing", "without colliding with", "without crashing into",
        "without striking", "without moving", "without tipping over", "without toppling",
        "not touching", "not hitting", "never touch", "never hit",
        "don't touch", "dont touch", "do not touch", "don't hit", "dont hit", "do not hit",
        "don't knock", "dont knock", "do not knock", "don't knock over", "do not knock over",
        "don't bump", "don't bump into", "do not bump into", "dont bump into",
        "don't disturb", "do not disturb", "don't collide with", "do not collide with",
        "don't crash into", "do not crash into", "don't topple", "do not topple",
        "don't run into", "do not run into", "don't move", "do not move",
        "watch out for", "look out for", "watch for", "beware of", "mind", "minding",
        "careful of", "careful with", "careful around", "careful near",
        "take care around", "taking care around", "take care near", "taking care near",
        "take care with", "taking care with",
        "obstacle", "obstacles",
    )
)

# Cues that follow the obstacles they mark ("with the kettle in the way").
OBSTACLE_CUES_AFTER: tuple[tuple[str, ...], ...] = tuple(
    tuple(cue.split())
    for cue in (
        "in the way", "is in the way", "are in the way", "is an obstacle",
        "are obstacles", "as an obstacle", "as obstacles", "is fragile", "are fragile",
    )
)

# Words that end a clause (an obstacle clause stops at one unless a noun phrase follows).
CLAUSE_BREAKS: frozenset[str] = frozenset(
    {"then", "while", "before", "after", "but", "so", "when", "once", "until", "and", "or",
     "also", "afterwards", "next", "finally", "please"}
)

DETERMINERS: frozenset[str] = frozenset(
    {"the", "a", "an", "this", "that", "these", "those", "my", "your", "its", "their", "our",
     "some", "any", "another"}
)
PLURAL_QUANTIFIERS: frozenset[str] = frozenset(
    {"all", "both", "every", "each", "two", "three", "four", "five", "several", "many"}
)
PREPOSITIONS: frozenset[str] = frozenset(
    {"into", "in", "onto", "on", "to", "from", "with", "near", "by", "beside", "inside",
     "toward", "towards", "over", "across", "at", "of", "under", "behind", "around",
     "using", "against", "through", "above", "below", "past", "along", "within", "upon",
     "for", "off", "out", "up", "down", "than"}
)

# Generic heads that take their category from context ("the red one", "the object").
GENERIC_HEADS: frozenset[str] = frozenset(
    {"one", "ones", "thing", "things", "object", "objects", "item", "items", "target",
     "targets", "others", "rest", "everything", "anything", "obstacle", "obstacles"}
)
PRONOUNS: frozenset[str] = frozenset(
    {"it", "them", "they", "this", "that", "those", "these", "itself", "me", "you", "i",
     "we", "us", "he", "she", "him", "her", "there", "here", "what", "which", "who"}
)

# Nouns that name no object of the scene: parts, contents, the robot, places.
NON_OBJECT_NOUNS: frozenset[str] = frozenset(
    """contents content stuff something nothing ball balls bead beads
    marble marbles sphere spheres pellet pellets bean beans rice grain grains water oil
    liquid sauce food soup handle handles rim edge edges lid top bottom side sides
    surface base centre center middle corner end ends inside outside interior tip bristles
    table tabletop desk counter floor workspace scene robot robots gripper grippers arm
    hand hands fingers finger claw effector end-effector tool way path route trajectory
    motion movement place position spot location area direction left right front back
    rear task job skill policy instruction instructions command please thanks time
    moment second seconds way direction manner care caution bit lot couple pair""".split()
)

# Colour words and their canonical names (docs/design.md's colours; a few common aliases).
COLOR_ALIASES: dict[str, str] = {
    "red": "red", "scarlet": "red", "crimson": "red", "maroon": "red",
    "green": "green", "lime": "green", "olive": "green",
    "blue": "blue", "navy": "blue", "azure": "blue",
    "yellow": "yellow", "golden": "yellow", "gold": "yellow",
    "orange": "orange",
    "purple": "purple", "violet": "purple", "lilac": "purple",
    "pink": "pink", "magenta": "pink", "rose": "pink",
    "white": "white", "ivory": "white",
    "black": "black",
    "gray": "gray", "grey": "gray",
    "brown": "brown", "tan": "brown",
    "silver": "silver", "metallic": "silver",
    "cyan": "cyan", "turquoise": "cyan", "teal": "cyan", "aqua": "cyan",
}
# Words that only shade a colour ("dark blue").
COLOR_SHADES: frozenset[str] = frozenset({"dark", "light", "bright", "pale", "deep"})

# Direction words: unit vectors (x, y) in the world frame; several add up ("front left").
DIRECTIONS: dict[str, tuple[float, float]] = {
    "left": (0.0, 1.0), "leftmost": (0.0, 1.0), "left-most": (0.0, 1.0),
    "left-hand": (0.0, 1.0), "lefthand": (0.0, 1.0),
    "right": (0.0, -1.0), "rightmost": (0.0, -1.0), "right-most": (0.0, -1.0),
    "right-hand": (0.0, -1.0), "righthand": (0.0, -1.0),
    "front": (1.0, 0.0), "frontmost": (1.0, 0.0), "far": (1.0, 0.0), "farther": (1.0, 0.0),
    "further": (1.0, 0.0), "back": (-1.0, 0.0), "rear": (-1.0, 0.0), "backmost": (-1.0, 0.0),
    "rearmost": (-1.0, 0.0), "near": (-1.0, 0.0), "nearer": (-1.0, 0.0),
    "closer": (-1.0, 0.0),
}
# Distance to the robot base: "nearest" picks the smallest, "farthest" the largest.
NEAREST_WORDS: frozenset[str] = frozenset({"nearest", "closest"})
FARTHEST_WORDS: frozenset[str] = frozenset({"farthest", "furthest", "farthest-away"})
MIDDLE_WORDS: frozenset[str] = frozenset({"middle", "center", "centre", "central", "centermost"})

# Ordinals count from the left (larger y first) unless "from the right" follows.
ORDINALS: dict[str, int] = {
    "first": 1, "1st": 1, "second": 2, "2nd": 2, "third": 3, "3rd": 3, "fourth": 4,
    "4th": 4, "fifth": 5, "5th": 5, "last": -1,
}

# Relations to another object ("the cube next to the bowl"): name -> kind.
RELATIONS: dict[tuple[str, ...], str] = {
    tuple(words.split()): kind
    for words, kind in (
        ("next to", "near"), ("near", "near"), ("near to", "near"), ("beside", "near"),
        ("by", "near"), ("close to", "near"), ("closest to", "near"),
        ("nearest to", "near"), ("nearest", "near"), ("closest", "near"),
        ("alongside", "near"), ("adjacent to", "near"), ("right by", "near"),
        ("right next to", "near"), ("farthest from", "far"), ("furthest from", "far"),
        ("far from", "far"), ("left of", "left"), ("to the left of", "left"),
        ("on the left of", "left"), ("right of", "right"), ("to the right of", "right"),
        ("on the right of", "right"), ("in front of", "front"), ("behind", "behind"),
        ("in back of", "behind"),
    )
}

# Forms of "to be": they join a phrase to its description ("the bowl that is white").
COPULAS: frozenset[str] = frozenset({"is", "are", "was", "were", "be", "being", "been"})

# Modal verbs that are not the category "can" when a pronoun follows ("can you ...").
MODALS: frozenset[str] = frozenset({"can", "could", "would", "will", "should", "must"})

# Glosses that describe each category for matching by meaning (open vocabulary): the
# category name alone is ambiguous for a small embedding model ("pan", "tape").
CATEGORY_GLOSSES: dict[str, str] = {
    "bowl": "a round bowl",
    "pan": "a frying pan for cooking",
    "bottle": "a bottle for drinks",
    "mug": "a coffee mug",
    "box": "a cardboard box",
    "kettle": "a kettle for boiling water",
    "phone": "a mobile phone",
    "laptop": "a laptop computer",
    "tape": "a roll of adhesive tape",
    "drawer": "a drawer of a cabinet",
    "brush": "a brush with bristles",
    "cube": "a small cube-shaped block",
    "button": "a push button switch",
    "bin": "a waste bin",
    "plate": "a dinner plate",
    "can": "a metal can",
    "cup": "a drinking cup",
    "block": "a toy block",
    "sphere": "a small ball",
}

# Phrasings a skill must not be taken for (an antonym is close in embedding space).
SKILL_ANTI_PHRASES: dict[str, tuple[str, ...]] = {
    "close_drawer": ("open the drawer", "pull the drawer open"),
    "tape_to_drawer": ("take the tape out of the drawer", "open the drawer"),
    "bottle_upright": ("knock the bottle over", "lay the bottle down"),
    "pick_and_lift": ("put the cube down", "drop the cube"),
    "push_button": ("release the button",),
}

# Extra phrasings of each skill for matching by meaning, beside its registry description.
SKILL_PHRASES: dict[str, tuple[str, ...]] = {
    "pour": ("pour the bowl into the pan", "empty the bowl into the pan"),
    "bottle_upright": ("stand the bottle upright", "set the fallen bottle up"),
    "tape_to_drawer": ("put the tape in the drawer", "place the tape into the drawer"),
    "brush": ("brush the pan", "sweep the pan with the brush"),
    "reach_target": ("reach the sphere", "move to the ball", "touch the sphere"),
    "pick_and_lift": ("pick up the cube", "lift the cube"),
    "push_button": ("press the button", "push the button"),
    "close_drawer": ("close the drawer", "shut the drawer"),
}
