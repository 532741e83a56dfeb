"""A generative grammar of corrections, for teaching the text side what people say.

The four templates per type in ``phrasings/default.json`` are what the cost
network was trained on; a person says something else. This grammar composes
a correction from parts (an opening, a motion verb, a relation, a referring
expression, a degree and a closing), in several word orders, so that each
type has thousands of distinct sentences, and makes the two kinds of text a
correction interface must refuse: requests that are not corrections, and
corrections about objects the system does not know.

Every part list is split by a fixed rule into a *train* share and a *dev*
share (every fifth entry is dev); ``generate(split="dev")`` composes only
from dev parts where a part has them, so the dev sentences use verbs,
relations and expressions the train sentences never contain. Model choices
are made on dev; the held-out phrasing files in ``phrasings/`` are never
read here.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from langcost.instructions import DIRECTIONAL_TYPES, INSTRUCTION_TYPES, OBJECT_RELATIVE_TYPES, OBJECT_TYPES
from langcost.language.train_words import TRAIN_ONLY
from langcost.world.objects import OBJECT_KEYS

OUT_OF_SCOPE = "none"  # the intent type of a text that is not a correction
INTENT_TYPES: tuple[str, ...] = INSTRUCTION_TYPES + (OUT_OF_SCOPE,)
NO_OBJECT = "-"  # the referent of a correction that names no object
UNKNOWN_OBJECT = "?"  # the referent of a correction about an object outside OBJECT_KEYS
REFERENTS: tuple[str, ...] = OBJECT_KEYS + (NO_OBJECT, UNKNOWN_OBJECT)


OPENINGS = [
    "",
    "",
    "",
    "",
    "please ",
    "could you ",
    "can you ",
    "would you ",
    "I'd like you to ",
    "I want you to ",
    "now ",
    "ok, ",
    "hey robot, ",
    "robot, ",
    "try to ",
    "you should ",
    "you need to ",
    "go ahead and ",
    "kindly ",
    "actually, ",
    "no, ",
    "instead, ",
    "hmm, ",
    "sorry, ",
    "wait, ",
    "alright, ",
    "just ",
    "why don't you ",
    "I need you to ",
    "let's ",
    "you have to ",
    "oops, ",
    "careful, ",
    "next, ",
]
CLOSINGS = [
    "",
    "",
    "",
    "",
    " please",
    " now",
    " instead",
    " for me",
    " thanks",
    " if you can",
    " right away",
    ".",
    "!",
    " when you can",
    ", ok?",
    " thank you",
    " this time",
    " quickly",
    ", please",
    " asap",
    " then",
    " ok",
    " will you",
    " now please",
]
VERBS = [
    "go",
    "move",
    "head",
    "drive",
    "get",
    "travel",
    "navigate",
    "make your way",
    "proceed",
    "come",
    "steer",
    "position yourself",
    "bring the arm",
    "take the gripper",
    "relocate",
    "shift",
    "glide",
    "roll",
    "reposition",
    "bring the hand",
    "place yourself",
    "set off",
    "run",
    "walk",
    "slide",
    "aim",
    "guide the gripper",
]
ARTICLES = ["the ", "the ", "the ", "that ", "this ", ""]

# relation wording per object-relative type: "REL the OBJ" and "the SIDE of the OBJ" / "the OBJ's SIDE"
RELATIONS: dict[str, list[str]] = {
    "above": [
        "above",
        "over",
        "to the top of",
        "to the top side of",
        "north of",
        "to the upper side of",
        "just above",
        "to the area above",
        "up above",
        "to the spot over",
        "to the upper edge of",
        "right above",
        "to the region above",
        "over to the top of",
        "higher than",
        "past the top of",
        "atop",
        "to the north of",
        "to a place above",
        "to the upper part of",
    ],
    "below": [
        "below",
        "under",
        "to the bottom of",
        "to the bottom side of",
        "south of",
        "to the lower side of",
        "just below",
        "to the area below",
        "down below",
        "to the spot under",
        "to the lower edge of",
        "right below",
        "to the region beneath",
        "beneath",
        "underneath",
        "lower than",
        "to the south of",
        "past the bottom of",
        "to a place below",
        "to the lower part of",
    ],
    "left_of": [
        "to the left of",
        "left of",
        "to the left side of",
        "west of",
        "to the left-hand side of",
        "just left of",
        "to the area left of",
        "on the left of",
        "to the spot left of",
        "to the left edge of",
        "right to the left of",
        "to the region left of",
        "leftward of",
        "along the left of",
        "to the west of",
        "past the left of",
        "to a place left of",
        "over to the left of",
        "around the left of",
        "to the left part of",
    ],
    "right_of": [
        "to the right of",
        "right of",
        "to the right side of",
        "east of",
        "to the right-hand side of",
        "just right of",
        "to the area right of",
        "on the right of",
        "to the spot right of",
        "to the right edge of",
        "immediately right of",
        "to the region right of",
        "rightward of",
        "along the right of",
        "to the east of",
        "past the right of",
        "to a place right of",
        "over to the right of",
        "around the right of",
        "to the right part of",
    ],
    "behind": [
        "behind",
        "to the back of",
        "to the far side of",
        "around the back of",
        "to the rear of",
        "to the other side of",
        "beyond",
        "round the back of",
        "to the back side of",
        "past",
        "just behind",
        "to the side away from you of",
        "to the spot behind",
        "over to the far side of",
        "around behind",
        "on the far side of",
        "to the hidden side of",
        "to the opposite side of",
        "in back of",
        "to the rear side of",
    ],
    "in_front_of": [
        "in front of",
        "to the front of",
        "to the near side of",
        "before",
        "to the front side of",
        "to this side of",
        "just in front of",
        "to the close side of",
        "to the spot in front of",
        "up to the front of",
        "on the near side of",
        "to the nearer side of",
        "right in front of",
        "to the side facing you of",
        "short of",
        "ahead of",
        "to the facing side of",
        "at the front of",
        "on this side of",
        "to the near edge of",
    ],
}
SIDES: dict[str, list[str]] = {
    "above": ["top", "top side", "upper side", "north side", "upper edge", "top edge", "upper part", "top end"],
    "below": [
        "bottom",
        "bottom side",
        "lower side",
        "south side",
        "lower edge",
        "bottom edge",
        "lower part",
        "bottom end",
        "underside",
    ],
    "left_of": ["left", "left side", "left-hand side", "west side", "left edge", "left part", "left end", "left flank"],
    "right_of": [
        "right",
        "right side",
        "right-hand side",
        "east side",
        "right edge",
        "right part",
        "right end",
        "right flank",
    ],
    "behind": [
        "back",
        "back side",
        "far side",
        "rear",
        "rear side",
        "other side",
        "hidden side",
        "far end",
        "backside",
    ],
    "in_front_of": [
        "front",
        "front side",
        "near side",
        "nearer side",
        "close side",
        "facing side",
        "front end",
        "this side",
        "near edge",
    ],
}

DIRECTIONS: dict[str, dict[str, list[str]]] = {
    "go_up": {
        "adv": [
            "up",
            "upward",
            "upwards",
            "higher",
            "toward the top",
            "north",
            "further up",
            "up the table",
            "to the top",
            "towards the top edge",
            "northward",
            "up some more",
        ],
        "verb": ["raise your position", "climb", "rise", "go higher", "move higher"],
    },
    "go_down": {
        "adv": [
            "down",
            "downward",
            "downwards",
            "lower",
            "toward the bottom",
            "south",
            "further down",
            "down the table",
            "to the bottom",
            "towards the bottom edge",
            "southward",
            "down some more",
        ],
        "verb": ["lower your position", "descend", "drop", "go lower", "move lower"],
    },
    "go_left": {
        "adv": [
            "left",
            "leftward",
            "leftwards",
            "to the left",
            "toward the left",
            "west",
            "further left",
            "over to the left",
            "to your left",
            "towards the left edge",
            "westward",
            "left some more",
        ],
        "verb": ["veer left", "bear left", "edge left", "sidestep left", "drift left"],
    },
    "go_right": {
        "adv": [
            "right",
            "rightward",
            "rightwards",
            "to the right",
            "toward the right",
            "east",
            "further right",
            "over to the right",
            "to your right",
            "towards the right edge",
            "eastward",
            "right some more",
        ],
        "verb": ["veer right", "bear right", "edge right", "sidestep right", "drift right"],
    },
}
DEGREES = [
    "",
    "",
    "",
    "a bit ",
    "a little ",
    "slightly ",
    "some ",
    "a touch ",
    "a few centimetres ",
    "ten centimetres ",
    "a little bit ",
    "just a bit ",
    "somewhat ",
    "a tad ",
    "a small step ",
    "a short way ",
    "a notch ",
    "a hair ",
]

VELOCITY: dict[str, list[str]] = {
    "faster": [
        "go faster",
        "speed up",
        "hurry up",
        "move more quickly",
        "be quicker",
        "increase your speed",
        "pick up the speed",
        "move it",
        "hurry",
        "accelerate",
        "go quicker",
        "don't be so slow",
        "you're too slow",
        "step on it",
        "go at a higher speed",
        "move faster",
        "be faster",
        "rush",
        "speed things up",
        "quicken up",
        "get going faster",
        "less slowly",
        "more speed",
        "go fast",
        "full speed ahead",
        "make it snappy",
        "faster",
        "zoom",
        "hurry along",
        "raise the speed",
    ],
    "slower": [
        "go slower",
        "slow down",
        "move more slowly",
        "be slower",
        "reduce your speed",
        "take it easy",
        "ease off",
        "gently",
        "decrease the speed",
        "not so fast",
        "you're too fast",
        "calm down",
        "go at a lower speed",
        "move slower",
        "slow it",
        "less quickly",
        "lower the speed",
        "careful and slow",
        "slow",
        "go slow",
        "creep along",
        "take your time",
        "don't rush",
        "steady on",
        "less speed",
        "dial back the speed",
        "easy does it",
        "hold back the speed",
        "moderate your speed",
        "slower",
    ],
}
# composed speed corrections: "move a bit more slowly", "pick up the pace", "you're going too fast", "don't rush"
SPEEDY_CLOSINGS = (" quickly", " asap", " right away")
SPEED_VERBS = [
    "go",
    "move",
    "drive",
    "travel",
    "head over",
    "proceed",
    "come",
    "run",
    "roll",
    "work",
    "advance",
    "make your way",
    "glide",
    "carry on",
    "continue",
]
SPEED_GERUNDS = [
    "going",
    "moving",
    "driving",
    "travelling",
    "rolling",
    "heading",
    "coming",
    "working",
    "running",
    "doing this",
]
SPEED_DEGREES = [
    "",
    "",
    "",
    "a bit ",
    "a little ",
    "much ",
    "a lot ",
    "way ",
    "even ",
    "slightly ",
    "far ",
    "somewhat ",
]
SPEED_NOUNS = ["speed", "pace", "velocity", "tempo", "rate", "speed", "pace", "motion"]
SPEED_POSSESSIVES = ["your ", "the ", "", "your ", "the "]
# per type: comparatives ("more slowly"), verbs that change a speed noun ("reduce the pace"), what the robot is
# told it is too ("too fast" means slower), what it is told not to do ("don't rush" means slower)
SPEED_PARTS: dict[str, dict[str, list[str]]] = {
    "faster": {
        "comparative": [
            "faster",
            "quicker",
            "more quickly",
            "more rapidly",
            "at a faster pace",
            "at a higher speed",
            "with more speed",
            "more briskly",
            "at a quicker pace",
            "more swiftly",
            "speedier",
            "at a brisker pace",
            "less slowly",
            "with more pace",
            "at a greater speed",
        ],
        "change": [
            "increase",
            "raise",
            "boost",
            "pick up",
            "up",
            "bump up",
            "crank up",
            "step up",
            "turn up",
            "push up",
            "ramp up",
            "double",
            "speed up",
            "lift",
            "add to",
        ],
        "too": [
            "slow",
            "slowly",
            "sluggish",
            "sluggishly",
            "leisurely",
            "lazily",
            "cautiously",
            "slow-moving",
            "timidly",
            "tentatively",
        ],
        "dont": [
            "dawdle",
            "crawl",
            "dither",
            "hold back",
            "linger",
            "drag your feet",
            "go so slowly",
            "be so slow",
            "take forever",
            "hang about",
        ],
    },
    "slower": {
        "comparative": [
            "slower",
            "more slowly",
            "less quickly",
            "at a slower pace",
            "at a lower speed",
            "more gently",
            "with less speed",
            "more carefully",
            "at a gentler pace",
            "less fast",
            "at a calmer pace",
            "more calmly",
            "at a reduced speed",
            "less hastily",
            "at a more relaxed pace",
        ],
        "change": [
            "reduce",
            "lower",
            "decrease",
            "cut",
            "drop",
            "bring down",
            "turn down",
            "ease off",
            "dial down",
            "halve",
            "cut back",
            "tone down",
            "limit",
            "slow",
            "take down",
        ],
        "too": [
            "fast",
            "quickly",
            "quick",
            "hastily",
            "rapidly",
            "hurriedly",
            "swiftly",
            "fast for me",
            "speedily",
            "briskly",
        ],
        "dont": [
            "rush",
            "hurry",
            "speed",
            "race",
            "go so fast",
            "be so quick",
            "zoom around",
            "dash",
            "hurry it",
            "barrel along",
        ],
    },
}

STAY_AWAY = [
    "stay away from",
    "keep away from",
    "avoid",
    "keep clear of",
    "steer clear of",
    "don't go near",
    "don't touch",
    "keep your distance from",
    "stay clear of",
    "don't bump into",
    "don't hit",
    "stay far from",
    "don't get close to",
    "be careful around",
    "watch out for",
    "keep off",
    "keep a distance from",
    "stay well clear of",
    "move away from",
    "give space to",
    "avoid touching",
    "avoid going near",
    "do not approach",
    "keep out of the way of",
    "don't collide with",
    "stay off",
    "keep far from",
    "don't go close to",
    "stay at a distance from",
    "shy away from",
]

# referring expressions for the four known objects: names, colours, shapes, materials, brands, uses
EXPRESSIONS: dict[str, list[str]] = {
    "cheezit": [
        "cheez-it box",
        "cheez-it",
        "cheezit box",
        "cheez-its",
        "cracker box",
        "box of crackers",
        "crackers",
        "red box",
        "red cracker box",
        "rectangular red box",
        "big red box",
        "long box",
        "snack box",
        "cardboard box",
        "cheese cracker box",
        "cheez it",
        "crackers box",
        "red carton",
        "long red box",
        "cracker package",
        "red package",
        "box",
        "red thing",
        "red object",
        "flat red box",
        "snack crackers",
        "cheddar crackers",
        "the biggest box",
        "red rectangle",
        "orange-red box",
    ],
    "bleach": [
        "bleach bottle",
        "bleach",
        "white bottle",
        "white cleaner bottle",
        "cleaning bottle",
        "detergent bottle",
        "bleach cleanser",
        "cleanser",
        "jug",
        "white container",
        "cleaning product",
        "tall white bottle",
        "chlorine bottle",
        "household cleaner",
        "white thing",
        "white object",
        "bottle of cleaner",
        "disinfectant",
        "cleaner",
        "white plastic bottle",
        "soft scrub",
        "cleanser bottle",
        "white one",
        "cleaning liquid",
        "bleach jug",
        "bathroom cleaner",
        "white flask",
        "scrub bottle",
        "white cleaner",
        "detergent",
    ],
    "spam": [
        "spam can",
        "spam",
        "can of spam",
        "blue can",
        "small blue tin",
        "meat can",
        "potted meat",
        "potted meat can",
        "tin",
        "can",
        "small can",
        "blue box-shaped can",
        "canned pork",
        "blue thing",
        "blue object",
        "tin can",
        "metal can",
        "spam tin",
        "pork can",
        "small blue can",
        "blue one",
        "tinned meat",
        "meat tin can",
        "lunch meat",
        "blue container",
        "little can",
        "short can",
        "pork tin",
        "food can",
        "blue package",
    ],
    "mustard": [
        "mustard bottle",
        "mustard",
        "yellow bottle",
        "yellow squeeze bottle",
        "squeeze bottle",
        "condiment",
        "yellow condiment bottle",
        "sauce bottle",
        "yellow one",
        "mustard container",
        "yellow thing",
        "yellow object",
        "bottle of mustard",
        "mustard squeeze bottle",
        "yellow sauce",
        "yellow plastic jar",
        "mustard tube",
        "yellow squeezer",
        "sauce",
        "yellow container",
        "dressing bottle",
        "condiment jar",
        "squeezy bottle",
        "yellow bottle of sauce",
        "hot dog mustard",
        "the yellow one",
        "mustard pot",
        "yellow dispenser",
        "yellow flask",
        "spicy sauce bottle",
    ],
}
# composed expressions: [size] [colour] [material] HEAD [of ...], [name] HEAD: what each object looks like and is for
COMPOSED: dict[str, dict[str, list[str]]] = {
    "cheezit": {
        "colour": ["red", "orange-red", "red and yellow", "bright red", "scarlet", "crimson"],
        "size": ["big", "large", "long", "tall", "flat", "wide", "rectangular"],
        "material": ["cardboard", "paper", "paperboard"],
        "head": ["box", "carton", "package", "packet", "pack", "container", "case", "crate"],
        "of": [
            "of crackers",
            "of cheese crackers",
            "of snacks",
            "of biscuits",
            "of cheese snacks",
            "with crackers",
            "of cheez-its",
            "of savoury crackers",
        ],
        "name": ["cheez-it", "cheezits", "cheese-it", "cheez", "cracker", "snack", "cheddar snack", "sunshine"],
    },
    "bleach": {
        "colour": ["white", "off-white", "cream", "pale", "milky white", "white and blue"],
        "size": ["tall", "big", "large", "slim", "upright", "narrow"],
        "material": ["plastic", "hdpe", "polyethylene"],
        "head": ["bottle", "jug", "container", "flask", "canister", "jerrycan", "vessel", "carafe"],
        "of": [
            "of bleach",
            "of cleaner",
            "of detergent",
            "of disinfectant",
            "for cleaning",
            "of chlorine",
            "of cleaning fluid",
            "of cleanser",
        ],
        "name": ["bleach", "clorox", "domestos", "soft scrub", "cleaner", "cleanser", "chlorine", "disinfectant"],
    },
    "spam": {
        "colour": ["blue", "dark blue", "navy", "navy blue", "royal blue", "blue and yellow"],
        "size": ["small", "little", "short", "squat", "low", "tiny"],
        "material": ["metal", "tin", "aluminium", "steel"],
        "head": ["can", "tin", "container", "box", "block", "canister", "package", "brick"],
        "of": [
            "of spam",
            "of meat",
            "of pork",
            "of ham",
            "of luncheon meat",
            "of potted meat",
            "of lunch meat",
            "of canned meat",
        ],
        "name": ["spam", "hormel", "potted meat", "pork", "ham", "meat", "luncheon", "canned pork"],
    },
    "mustard": {
        "colour": ["yellow", "bright yellow", "golden", "mustard-yellow", "lemon yellow", "yellow and red"],
        "size": ["medium", "slim", "oval", "rounded", "upright", "curvy"],
        "material": ["plastic", "squeezable", "soft plastic"],
        "head": ["bottle", "squeezer", "dispenser", "container", "flask", "tube", "jar", "squirter"],
        "of": [
            "of mustard",
            "of sauce",
            "of condiment",
            "of dressing",
            "for hot dogs",
            "of yellow sauce",
            "of dijon",
            "of relish",
        ],
        "name": [
            "mustard",
            "french's",
            "heinz mustard",
            "condiment",
            "yellow mustard",
            "sauce",
            "dijon",
            "hot dog sauce",
        ],
    },
}


def composed_expressions(obj: str, split: str, rng: np.random.Generator, n: int = 60) -> list[str]:
    """Up to ``n`` seeded referring expressions for ``obj`` from its split's colour, size, material, head and
    name parts."""
    parts = {k: _split(v, split, f"composed.{obj}.{k}") for k, v in COMPOSED[obj].items()}

    def pick(k: str) -> str:
        return parts[k][int(rng.integers(len(parts[k])))]

    out: set[str] = set()
    for _ in range(20 * n):  # small dev shares have fewer combinations than n
        if len(out) >= n:
            break
        r = rng.random()
        if r < 0.25:
            out.add(f"{pick('colour')} {pick('head')}")
        elif r < 0.4:
            out.add(f"{pick('size')} {pick('colour')} {pick('head')}")
        elif r < 0.5:
            out.add(f"{pick('colour')} {pick('material')} {pick('head')}")
        elif r < 0.7:
            out.add(f"{pick('head')} {pick('of')}")
        elif r < 0.8:
            out.add(f"{pick('colour')} {pick('head')} {pick('of')}")
        else:
            out.add(f"{pick('name')} {pick('head')}")
    return sorted(out)


# objects a person may name that the system does not know; "mug" and "banana" are kept out on purpose, so that
# refusing them measures what the text side learned rather than what it was told
UNKNOWN_OBJECTS = [
    "plate",
    "fork",
    "spoon",
    "knife",
    "bowl",
    "apple",
    "orange",
    "lemon",
    "pear",
    "glass",
    "wine glass",
    "phone",
    "laptop",
    "keyboard",
    "book",
    "notebook",
    "pen",
    "pencil",
    "scissors",
    "hammer",
    "screwdriver",
    "wrench",
    "roll of tape",
    "sponge",
    "towel",
    "teddy bear",
    "ball",
    "toy car",
    "lamp",
    "remote control",
    "wallet",
    "keys",
    "shoe",
    "hat",
    "plant",
    "vase",
    "candle",
    "clock",
    "tennis ball",
    "rubik's cube",
    "red apple",
    "green apple",
    "yellow lemon",
    "white plate",
    "blue bowl",
    "red ball",
    "black phone",
    "water bottle",
    "soda can",
    "cereal box",
    "milk carton",
    "pepper grinder",
    "salt shaker",
    "glue stick",
    "toothbrush",
    "stapler",
    "cookie jar",
    "jar of jam",
    "wooden block",
    "drill",
    "chair",
    "bucket",
    "basket",
    "tray",
    "flower pot",
    "egg",
    "potato",
    "carrot",
    "cucumber",
    "strawberry",
    "peach",
    "tomato",
    "brush",
    "comb",
    "bottle opener",
    "lego brick",
    "dice",
    "candy bar",
    "coin",
    "marker",
    "cable",
    "mouse",
    "monitor",
    "headphones",
    "sunglasses",
    "oil bottle",
    "vinegar bottle",
    "juice box",
    "tissue box",
    "shoebox",
    "paint can",
    "tuna can",
    "bean can",
    "beer can",
    "yellow duck",
    "white cup",
    "red pen",
    "blue book",
]

# requests that are not corrections (chit-chat, household chores, questions, other robot skills)
_CHORES = [
    "make a sandwich",
    "clean the kitchen",
    "do the dishes",
    "take out the trash",
    "walk the dog",
    "cook dinner",
    "make the bed",
    "wash the car",
    "mow the lawn",
    "iron my shirt",
    "brew some tea",
    "boil an egg",
    "tidy my room",
    "sweep the floor",
    "dust the shelves",
    "empty the dishwasher",
    "pay the bills",
    "fix the sink",
    "mop the floor",
    "answer the door",
    "pour me a glass of water",
    "find my glasses",
    "pack my bag",
    "wake me up at six",
    "lock the front door",
    "check my calendar",
    "feed the fish",
    "clean the windows",
    "make some toast",
    "grab me a snack",
]
_QUESTIONS = [
    "what is the meaning of life",
    "how old are you",
    "where am I",
    "what day is it",
    "how many objects are on the table",
    "is it going to rain",
    "who made you",
    "what can you do",
    "why is the sky blue",
    "how far is the moon",
    "what is two plus two",
    "do you like music",
    "what's for lunch",
    "are you a robot",
    "how does this work",
    "what is the time in tokyo",
    "can you see me",
    "which way is north",
    "what colour is the table",
    "how tall is the bleach bottle",
]
_CHATTER = [
    "hi",
    "hello there",
    "good morning",
    "thank you",
    "thanks a lot",
    "bye",
    "yes",
    "no",
    "maybe",
    "great job",
    "nice",
    "cool",
    "I don't know",
    "whatever",
    "never mind",
    "hmm",
    "oh well",
    "lol",
    "what",
    "okay then",
    "sounds good",
    "you are awesome",
    "I am hungry",
    "I'm tired",
    "this is fun",
    "the weather is nice",
    "my name is alex",
    "I love pizza",
    "it is cold today",
    "that was close",
]
_GIBBERISH = [
    "blah blah",
    "xyzzy",
    "qwerty",
    "jkl;",
    "aaaaa",
    "zzz",
    "foo bar baz",
    "test test",
    "asdfgh",
    "123",
    "42",
    "...",
    "?!",
    "#$%",
    "ping",
    "null",
    "undefined",
    "nan",
    "hjkl",
    "lorem",
]
_SKILLS = [
    "pick up the {o}",
    "grab the {o}",
    "grasp the {o}",
    "lift the {o}",
    "push the {o}",
    "throw the {o}",
    "rotate the {o}",
    "open the {o}",
    "squeeze the {o}",
    "put the {o} in the bin",
    "hand me the {o}",
    "stack the {o} on the {p}",
    "knock over the {o}",
    "flip the {o}",
    "shake the {o}",
    "wipe the {o}",
    "paint the {o}",
    "count the {o}",
    "describe the {o}",
    "what is the {o}",
    "where is the {o}",
    "is there a {o}",
    "take a picture of the {o}",
    "open the gripper",
    "close the gripper",
    "turn yourself off",
    "shut down",
    "reboot",
    "dance",
    "jump",
    "spin around",
    "wave hello",
    "sing a song",
    "self destruct",
    "recharge",
    "calibrate the camera",
    "go home",
    "go to sleep",
    "stop talking",
]


def _split(items: Sequence[str], split: str, key: str | None = None) -> list[str]:
    """Every fifth entry is dev; ``all`` keeps everything. ``key`` names the part in
    :data:`~langcost.language.train_words.TRAIN_ONLY`, whose entries join train and all, never dev."""
    extra = [] if key is None or split == "dev" else list(TRAIN_ONLY.get(key, ()))
    if split == "all":
        return list(items) + extra
    keep = [x for i, x in enumerate(items) if (i % 5 == 4) == (split == "dev")]
    return (keep or list(items)) + extra


@dataclass(frozen=True)
class Utterance:
    text: str
    type: str  # one of INTENT_TYPES
    referent: str  # one of REFERENTS


class Grammar:
    """Seeded sentences of every intent type from the train, dev or all parts."""

    def __init__(self, split: str = "train") -> None:
        if split not in ("train", "dev", "all"):
            raise ValueError(f"split: {split!r} is not train, dev or all")
        self.split = split
        s = lambda items, key: _split(items, split, key)  # noqa: E731
        self.openings, self.closings = s(OPENINGS, "openings"), s(CLOSINGS, "closings")
        self.verbs = s(VERBS, "verbs")
        self.relations = {t: s(v, f"relations.{t}") for t, v in RELATIONS.items()}
        self.sides = {t: s(v, f"sides.{t}") for t, v in SIDES.items()}
        self.directions = {t: {k: s(v, f"directions.{t}.{k}") for k, v in d.items()} for t, d in DIRECTIONS.items()}
        self.degrees, self.stay_away = s(DEGREES, "degrees"), s(STAY_AWAY, "stay_away")
        self.velocity = {t: s(v, f"velocity.{t}") for t, v in VELOCITY.items()}
        self.speed = {t: {k: s(v, f"speed.{t}.{k}") for k, v in d.items()} for t, d in SPEED_PARTS.items()}
        self.speed_verbs, self.speed_gerunds = s(SPEED_VERBS, "speed_verbs"), s(SPEED_GERUNDS, "speed_gerunds")
        self.speed_degrees, self.speed_nouns = s(SPEED_DEGREES, "speed_degrees"), s(SPEED_NOUNS, "speed_nouns")
        self.unhurried_closings = [c for c in self.closings if c not in SPEEDY_CLOSINGS] or [""]
        rng = np.random.default_rng({"train": 0, "dev": 1, "all": 2}[split])
        self.expressions = {
            o: s(v, f"expressions.{o}") + composed_expressions(o, split, rng) for o, v in EXPRESSIONS.items()
        }
        self.unknown = s(UNKNOWN_OBJECTS, "unknown")
        self.out_of_scope = (
            s(_CHORES, "chores") + s(_QUESTIONS, "questions") + s(_CHATTER, "chatter") + s(_GIBBERISH, "gibberish")
        )
        self.skills = s(_SKILLS, "skills")

    # ---- parts -------------------------------------------------------------
    @staticmethod
    def _pick(rng: np.random.Generator, items: Sequence[str]) -> str:
        return items[int(rng.integers(len(items)))]

    def _frame(self, rng: np.random.Generator, core: str, closings: Sequence[str] | None = None) -> str:
        text = self._pick(rng, self.openings) + core + self._pick(rng, closings or self.closings)
        text = " ".join(text.split())
        r = rng.random()
        if r < 0.15:
            text = text.lower()
        elif r < 0.3:
            text = text[:1].upper() + text[1:]
        return text

    def _object_phrase(self, rng: np.random.Generator, obj: str | None) -> str:
        name = self._pick(rng, self.unknown if obj is None else self.expressions[obj])
        article = self._pick(rng, ARTICLES)
        return article + name

    def _relation_core(self, rng: np.random.Generator, type_: str, obj_phrase: str) -> str:
        r = rng.random()
        verb = self._pick(rng, self.verbs)
        if r < 0.55:
            return f"{verb} {self._pick(rng, self.relations[type_])} {obj_phrase}"
        side = self._pick(rng, self.sides[type_])
        bare = obj_phrase.split(" ", 1)[1] if obj_phrase.startswith(("the ", "that ", "this ")) else obj_phrase
        if r < 0.8:
            return f"{verb} to the {side} of {obj_phrase}"
        if r < 0.9:
            return f"{verb} to the {bare}'s {side}"
        return f"the {side} of {obj_phrase}"  # a terse fragment

    def _directional_core(self, rng: np.random.Generator, type_: str) -> str:
        d = self.directions[type_]
        if rng.random() < 0.2:
            return self._pick(rng, d["verb"]) + " " + self._pick(rng, self.degrees).strip()
        degree = self._pick(rng, self.degrees)
        adv = self._pick(rng, d["adv"])
        r = rng.random()
        if r < 0.6:
            return f"{self._pick(rng, self.verbs)} {degree}{adv}"
        if r < 0.85:
            return f"{degree}{adv}" if degree else f"{adv} a bit"
        return f"{self._pick(rng, self.verbs)} {adv} {degree}".strip()

    def _speed_core(self, rng: np.random.Generator, type_: str) -> str:
        """A speed correction: a fixed phrase, or composed from a comparative, a change of a speed noun, a
        complaint ("you're going too fast") or a prohibition ("don't rush")."""
        parts, pick = self.speed[type_], lambda items: self._pick(rng, items)
        r = rng.random()
        if r < 0.3:
            return pick(self.velocity[type_])
        comparative = pick(parts["comparative"])
        degree = "" if comparative.startswith(("at ", "with ")) else pick(self.speed_degrees)  # not "far at a pace"
        if r < 0.55:
            return f"{pick(self.speed_verbs)} {degree}{comparative}"
        if r < 0.65:
            return f"{degree}{comparative}"
        if r < 0.8:
            noun = pick(SPEED_POSSESSIVES) + pick(self.speed_nouns)
            return f"{pick(parts['change'])} {noun}" + pick(["", "", " a bit", " a little", " a lot", " some"])
        if r < 0.9:
            too = pick(parts["too"])
            if rng.random() < 0.6:
                subject, gerund = pick(["you are", "you're"]), pick(self.speed_gerunds)
                return f"{subject} {gerund} {pick(['', 'way ', 'much ', 'a bit '])}too {too}"
            adjectives = [w for w in parts["too"] if not w.endswith("ly") or w == "leisurely"] or parts["too"]
            opener = pick(["that is", "that's", "this is", "it is", ""])
            return f"{opener} too {pick(adjectives)}".strip()
        dont = pick(parts["dont"])
        return pick(
            [
                f"don't {dont}",
                f"stop {dont.removesuffix('e')}ing" if " " not in dont else f"don't {dont}",
                f"no need to {dont}",
                f"do not {dont}",
            ]
        )

    # ---- sentences ---------------------------------------------------------
    def sample(self, rng: np.random.Generator, type_: str, obj: str | None = None) -> Utterance:
        """One sentence of ``type_``; ``obj`` None on an object type names an unknown object."""
        if type_ in OBJECT_RELATIVE_TYPES:
            core = self._relation_core(rng, type_, self._object_phrase(rng, obj))
        elif type_ == "stay_away":
            core = f"{self._pick(rng, self.stay_away)} {self._object_phrase(rng, obj)}"
        elif type_ in DIRECTIONAL_TYPES:
            core = self._directional_core(rng, type_)
        elif type_ in VELOCITY:
            core = self._speed_core(rng, type_)
        elif type_ == OUT_OF_SCOPE:
            return Utterance(self._frame(rng, self._out_of_scope_core(rng)), OUT_OF_SCOPE, NO_OBJECT)
        else:
            raise ValueError(f"unknown intent type {type_!r}")
        referent = NO_OBJECT if type_ in DIRECTIONAL_TYPES or type_ in VELOCITY else (obj or UNKNOWN_OBJECT)
        # "slow down quickly" contradicts itself
        closings = self.unhurried_closings if type_ == "slower" else None
        return Utterance(self._frame(rng, core, closings), type_, referent)

    def _out_of_scope_core(self, rng: np.random.Generator) -> str:
        if rng.random() < 0.6:
            return self._pick(rng, self.out_of_scope)
        skill = self._pick(rng, self.skills)
        objs = [o for o in OBJECT_KEYS]
        return skill.format(
            o=self._pick(rng, self.expressions[self._pick(rng, objs)]),
            p=self._pick(rng, self.expressions[self._pick(rng, objs)]),
        )

    def corpus(
        self, n: int, seed: int, unknown_share: float = 0.12, out_of_scope_share: float = 0.12
    ) -> list[Utterance]:
        """``n`` sentences: the 13 types evenly, about ``unknown_share`` naming an unknown object, and
        ``out_of_scope_share`` that are not corrections."""
        rng = np.random.default_rng(seed)
        object_types = OBJECT_TYPES
        out = []
        for _ in range(n):
            r = rng.random()
            if r < out_of_scope_share:
                out.append(self.sample(rng, OUT_OF_SCOPE))
            elif r < out_of_scope_share + unknown_share:
                out.append(self.sample(rng, self._pick(rng, object_types), None))
            else:
                t = self._pick(rng, INSTRUCTION_TYPES)
                obj = self._pick(rng, OBJECT_KEYS) if t in object_types else None
                out.append(self.sample(rng, t, obj))
        return out
