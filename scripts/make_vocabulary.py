"""Derive `src/sga/data/synth/vocabulary.json` from the ScanNet v2 label map.

Usage: `python scripts/make_vocabulary.py [TSV] [OUT]`. The tsv is read, never
shipped: the JSON keeps per category its instance count, raw names, NYU40 class,
fine-grained family (categories sharing an NYU40 class), a typical box size (our own
priors, metres, length >= width >= height not required), a placement type
(`floor`, `wall`, `on_top`), whether it can carry objects (`support`), whether a rescan
may move it (`movable`) and the height of its centre for wall objects.
"""

from __future__ import annotations

import csv
import json
import sys
from collections import Counter, defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TSV = ROOT.parent / "shared" / "data" / "scannet" / "scannetv2-labels.combined.tsv"
OUT = ROOT / "src" / "sga" / "data" / "synth" / "vocabulary.json"

SKIP_NYU = {"wall", "floor", "ceiling", "person"}

# (length, width, height) in metres, placement, centre height for wall objects
PRIORS: dict[str, tuple[tuple[float, float, float], str, float]] = {
    "chair": ((0.5, 0.5, 0.9), "floor", 0),
    "office chair": ((0.65, 0.65, 1.05), "floor", 0),
    "armchair": ((0.85, 0.8, 0.9), "floor", 0),
    "sofa chair": ((0.85, 0.8, 0.85), "floor", 0),
    "folded chair": ((0.45, 0.1, 0.85), "floor", 0),
    "stool": ((0.4, 0.4, 0.6), "floor", 0),
    "table": ((1.4, 0.8, 0.75), "floor", 0),
    "coffee table": ((1.0, 0.55, 0.45), "floor", 0),
    "end table": ((0.55, 0.5, 0.6), "floor", 0),
    "dining table": ((1.6, 0.9, 0.75), "floor", 0),
    "round table": ((0.9, 0.9, 0.75), "floor", 0),
    "desk": ((1.4, 0.7, 0.75), "floor", 0),
    "couch": ((2.0, 0.9, 0.85), "floor", 0),
    "bed": ((2.0, 1.5, 0.6), "floor", 0),
    "mattress": ((1.9, 1.3, 0.25), "floor", 0),
    "cabinet": ((0.9, 0.5, 0.9), "floor", 0),
    "kitchen cabinet": ((0.8, 0.6, 0.9), "floor", 0),
    "file cabinet": ((0.5, 0.6, 1.0), "floor", 0),
    "bathroom vanity": ((1.0, 0.55, 0.85), "floor", 0),
    "bathroom cabinet": ((0.6, 0.3, 0.7), "wall", 1.5),
    "shelf": ((1.0, 0.35, 1.6), "floor", 0),
    "bookshelf": ((0.9, 0.35, 1.8), "floor", 0),
    "dresser": ((1.2, 0.5, 0.9), "floor", 0),
    "nightstand": ((0.5, 0.45, 0.6), "floor", 0),
    "wardrobe": ((1.2, 0.6, 2.0), "floor", 0),
    "closet": ((1.5, 0.6, 2.1), "floor", 0),
    "kitchen counter": ((2.0, 0.65, 0.9), "floor", 0),
    "counter": ((1.6, 0.6, 0.9), "floor", 0),
    "bathroom counter": ((1.2, 0.55, 0.85), "floor", 0),
    "kitchen island": ((1.8, 0.9, 0.9), "floor", 0),
    "toilet": ((0.7, 0.4, 0.75), "floor", 0),
    "bathtub": ((1.6, 0.75, 0.55), "floor", 0),
    "refrigerator": ((0.8, 0.75, 1.8), "floor", 0),
    "mini fridge": ((0.5, 0.5, 0.8), "floor", 0),
    "trash can": ((0.35, 0.3, 0.5), "floor", 0),
    "recycling bin": ((0.4, 0.35, 0.6), "floor", 0),
    "trash bin": ((0.35, 0.3, 0.5), "floor", 0),
    "radiator": ((1.0, 0.15, 0.6), "wall", 0.4),
    "ottoman": ((0.6, 0.6, 0.45), "floor", 0),
    "bench": ((1.3, 0.4, 0.45), "floor", 0),
    "tv stand": ((1.2, 0.45, 0.55), "floor", 0),
    "piano": ((1.5, 0.6, 1.2), "floor", 0),
    "washing machine": ((0.6, 0.6, 0.85), "floor", 0),
    "clothes dryer": ((0.6, 0.6, 0.85), "floor", 0),
    "stove": ((0.75, 0.65, 0.9), "floor", 0),
    "oven": ((0.6, 0.6, 0.6), "floor", 0),
    "dishwasher": ((0.6, 0.6, 0.85), "floor", 0),
    "printer": ((0.5, 0.45, 0.35), "on_top", 0),
    "copier": ((1.0, 0.7, 1.2), "floor", 0),
    "door": ((0.9, 0.08, 2.05), "wall", 1.02),
    "doorframe": ((1.05, 0.15, 2.15), "wall", 1.07),
    "closet door": ((0.9, 0.06, 2.05), "wall", 1.02),
    "bathroom stall door": ((0.7, 0.05, 1.7), "wall", 1.1),
    "window": ((1.2, 0.1, 1.3), "wall", 1.5),
    "windowsill": ((1.2, 0.25, 0.06), "wall", 0.9),
    "blinds": ((1.2, 0.05, 1.3), "wall", 1.55),
    "curtain": ((1.5, 0.15, 2.2), "wall", 1.25),
    "shower curtain": ((1.5, 0.05, 1.8), "wall", 1.2),
    "picture": ((0.6, 0.04, 0.5), "wall", 1.6),
    "poster": ((0.6, 0.02, 0.9), "wall", 1.6),
    "mirror": ((0.6, 0.04, 0.9), "wall", 1.5),
    "whiteboard": ((1.8, 0.05, 1.2), "wall", 1.4),
    "blackboard": ((1.8, 0.05, 1.2), "wall", 1.4),
    "board": ((1.2, 0.05, 0.9), "wall", 1.4),
    "bulletin board": ((1.0, 0.04, 0.8), "wall", 1.5),
    "projector screen": ((2.0, 0.05, 1.5), "wall", 1.8),
    "tv": ((1.1, 0.15, 0.65), "on_top", 0),
    "monitor": ((0.55, 0.2, 0.4), "on_top", 0),
    "clock": ((0.3, 0.05, 0.3), "wall", 1.9),
    "light switch": ((0.08, 0.02, 0.12), "wall", 1.2),
    "power outlet": ((0.08, 0.02, 0.1), "wall", 0.3),
    "thermostat": ((0.1, 0.03, 0.1), "wall", 1.5),
    "fire extinguisher": ((0.18, 0.15, 0.5), "wall", 0.6),
    "fire alarm": ((0.12, 0.05, 0.12), "wall", 2.1),
    "paper towel dispenser": ((0.3, 0.15, 0.35), "wall", 1.3),
    "soap dispenser": ((0.1, 0.1, 0.2), "on_top", 0),
    "toilet paper dispenser": ((0.25, 0.12, 0.25), "wall", 0.7),
    "ceiling light": ((0.6, 0.6, 0.1), "wall", 2.6),
    "light": ((0.4, 0.4, 0.15), "wall", 2.5),
    "range hood": ((0.8, 0.5, 0.4), "wall", 1.9),
    "sign": ((0.3, 0.02, 0.2), "wall", 1.8),
    "towel": ((0.5, 0.08, 0.7), "wall", 1.2),
    "calendar": ((0.3, 0.01, 0.45), "wall", 1.5),
    "shower": ((0.9, 0.9, 2.0), "floor", 0),
    "book": ((0.3, 0.22, 0.2), "on_top", 0),
    "box": ((0.45, 0.35, 0.3), "on_top", 0),
    "object": ((0.3, 0.25, 0.25), "on_top", 0),
    "pillow": ((0.55, 0.4, 0.15), "on_top", 0),
    "cushion": ((0.45, 0.45, 0.12), "on_top", 0),
    "lamp": ((0.35, 0.35, 0.55), "on_top", 0),
    "backpack": ((0.35, 0.25, 0.45), "floor", 0),
    "bag": ((0.4, 0.2, 0.35), "floor", 0),
    "suitcase": ((0.5, 0.3, 0.7), "floor", 0),
    "clothes": ((0.5, 0.4, 0.15), "on_top", 0),
    "jacket": ((0.5, 0.35, 0.1), "on_top", 0),
    "shoe": ((0.3, 0.12, 0.12), "floor", 0),
    "plant": ((0.4, 0.4, 0.7), "floor", 0),
    "potted plant": ((0.3, 0.3, 0.45), "on_top", 0),
    "keyboard": ((0.45, 0.15, 0.04), "on_top", 0),
    "mouse": ((0.11, 0.06, 0.04), "on_top", 0),
    "laptop": ((0.35, 0.25, 0.05), "on_top", 0),
    "computer tower": ((0.45, 0.2, 0.45), "floor", 0),
    "telephone": ((0.2, 0.18, 0.1), "on_top", 0),
    "cup": ((0.09, 0.09, 0.11), "on_top", 0),
    "bottle": ((0.08, 0.08, 0.25), "on_top", 0),
    "water bottle": ((0.07, 0.07, 0.22), "on_top", 0),
    "toilet paper": ((0.12, 0.12, 0.11), "on_top", 0),
    "microwave": ((0.5, 0.38, 0.3), "on_top", 0),
    "toaster oven": ((0.45, 0.35, 0.27), "on_top", 0),
    "coffee maker": ((0.25, 0.25, 0.35), "on_top", 0),
    "sink": ((0.6, 0.45, 0.2), "on_top", 0),
    "fan": ((0.4, 0.35, 0.9), "floor", 0),
    "tissue box": ((0.24, 0.12, 0.1), "on_top", 0),
    "paper": ((0.3, 0.21, 0.02), "on_top", 0),
    "blanket": ((1.2, 0.8, 0.1), "on_top", 0),
    "speaker": ((0.2, 0.2, 0.3), "on_top", 0),
    "basket": ((0.4, 0.3, 0.3), "floor", 0),
    "laundry basket": ((0.55, 0.4, 0.5), "floor", 0),
    "laundry hamper": ((0.5, 0.4, 0.6), "floor", 0),
    "bicycle": ((1.7, 0.5, 1.0), "floor", 0),
    "guitar": ((1.0, 0.35, 0.12), "floor", 0),
    "guitar case": ((1.1, 0.4, 0.15), "floor", 0),
    "dish rack": ((0.45, 0.35, 0.15), "on_top", 0),
    "storage bin": ((0.5, 0.35, 0.3), "floor", 0),
    "mat": ((0.9, 0.6, 0.02), "floor", 0),
    "ladder": ((0.5, 0.1, 1.8), "floor", 0),
    "scale": ((0.32, 0.3, 0.05), "floor", 0),
    "bucket": ((0.3, 0.3, 0.35), "floor", 0),
    "vacuum cleaner": ((0.3, 0.3, 1.1), "floor", 0),
    "cart": ((0.9, 0.5, 0.9), "floor", 0),
    "column": ((0.4, 0.4, 2.6), "floor", 0),
    "pillar": ((0.4, 0.4, 2.6), "floor", 0),
    "stairs": ((2.0, 1.0, 1.5), "floor", 0),
    "rail": ((1.5, 0.05, 0.05), "wall", 0.9),
    "bar": ((0.8, 0.05, 0.05), "wall", 0.9),
    "pipe": ((1.0, 0.08, 0.08), "wall", 2.3),
    "ledge": ((1.2, 0.2, 0.05), "wall", 1.0),
}

SUPPORTS = {
    "table",
    "coffee table",
    "end table",
    "dining table",
    "round table",
    "desk",
    "cabinet",
    "kitchen cabinet",
    "file cabinet",
    "bathroom vanity",
    "dresser",
    "nightstand",
    "kitchen counter",
    "counter",
    "bathroom counter",
    "kitchen island",
    "shelf",
    "bookshelf",
    "bed",
    "couch",
    "tv stand",
    "ottoman",
    "bench",
    "washing machine",
    "clothes dryer",
    "stove",
    "mini fridge",
}

FLOOR_NYU = {
    "chair",
    "table",
    "desk",
    "sofa",
    "bed",
    "cabinet",
    "bookshelf",
    "shelves",
    "dresser",
    "night stand",
    "toilet",
    "bathtub",
    "refridgerator",
    "counter",
    "otherfurniture",
    "floor mat",
}
WALL_NYU = {
    "door",
    "window",
    "picture",
    "curtain",
    "mirror",
    "whiteboard",
    "blinds",
    "shower curtain",
}
WALL_WORDS = (
    "switch",
    "outlet",
    "sign",
    "dispenser",
    "hanger",
    "rod",
    "rack",
    "vent",
    "alarm",
    "detector",
    "frame",
    "board",
    "screen",
    "poster",
    "banner",
    "hanging",
    "light",
    "shelf",
    "panel",
)
FLOOR_WORDS = (
    "bin",
    "can",
    "machine",
    "stand",
    "table",
    "cooler",
    "heater",
    "stairs",
    "crate",
    "cart",
    "bike",
    "mat",
    "bag",
)

NYU_FALLBACK = {
    "chair": (0.55, 0.55, 0.9),
    "table": (1.2, 0.7, 0.75),
    "door": (0.9, 0.08, 2.05),
    "cabinet": (0.8, 0.5, 0.9),
    "bed": (2.0, 1.4, 0.6),
    "shelves": (1.0, 0.4, 1.5),
    "lamp": (0.35, 0.35, 0.55),
    "refridgerator": (0.7, 0.7, 1.5),
    "counter": (1.5, 0.6, 0.9),
    "clothes": (0.5, 0.4, 0.15),
    "box": (0.4, 0.3, 0.3),
    "bag": (0.4, 0.25, 0.35),
    "picture": (0.6, 0.04, 0.5),
    "pillow": (0.5, 0.4, 0.15),
    "towel": (0.5, 0.08, 0.7),
    "sofa": (2.0, 0.9, 0.85),
    "toilet": (0.7, 0.4, 0.75),
    "books": (0.3, 0.22, 0.2),
    "floor mat": (0.9, 0.6, 0.02),
    "otherfurniture": (1.0, 0.6, 0.9),
    "otherstructure": (1.0, 0.3, 1.0),
    "otherprop": (0.3, 0.25, 0.25),
}
WALL_Z = {
    "door": 1.02,
    "window": 1.5,
    "picture": 1.6,
    "curtain": 1.25,
    "mirror": 1.5,
    "whiteboard": 1.4,
    "blinds": 1.55,
    "shower curtain": 1.2,
}

# attribute words for open-vocabulary paraphrases ("white office chair")
COLOURS = [
    "white",
    "black",
    "grey",
    "brown",
    "beige",
    "blue",
    "red",
    "green",
    "wooden",
    "metal",
    "dark",
    "light brown",
    "silver",
    "yellow",
]
SIZES = ["small", "large", "tall", "low", "wide", "round", "square", "old", "modern"]
# fine-grained / everyday objects an image tagger adds that ScanNet rarely labels
EXTRA = {
    "cable": ((0.6, 0.03, 0.03), "on_top"),
    "power strip": ((0.35, 0.06, 0.04), "floor"),
    "water bottle": ((0.07, 0.07, 0.22), "on_top"),
    "mug": ((0.09, 0.09, 0.1), "on_top"),
    "remote control": ((0.18, 0.05, 0.02), "on_top"),
    "phone": ((0.15, 0.07, 0.01), "on_top"),
    "charger": ((0.08, 0.05, 0.03), "on_top"),
    "pen holder": ((0.08, 0.08, 0.11), "on_top"),
    "notebook": ((0.25, 0.18, 0.02), "on_top"),
    "headphones": ((0.2, 0.18, 0.08), "on_top"),
    "light switch": ((0.08, 0.02, 0.12), "wall"),
    "power outlet": ((0.08, 0.02, 0.1), "wall"),
    "wall socket": ((0.08, 0.02, 0.08), "wall"),
    "smoke detector": ((0.12, 0.12, 0.05), "wall"),
    "picture frame": ((0.25, 0.04, 0.3), "on_top"),
    "vase": ((0.15, 0.15, 0.3), "on_top"),
    "candle": ((0.07, 0.07, 0.1), "on_top"),
    "plate": ((0.25, 0.25, 0.03), "on_top"),
    "bowl": ((0.18, 0.18, 0.08), "on_top"),
    "glass": ((0.07, 0.07, 0.12), "on_top"),
    "soap bottle": ((0.07, 0.05, 0.18), "on_top"),
    "toothbrush holder": ((0.07, 0.07, 0.12), "on_top"),
    "hand towel": ((0.3, 0.05, 0.4), "wall"),
    "coat hook": ((0.1, 0.05, 0.1), "wall"),
    "shoe rack": ((0.8, 0.3, 0.5), "floor"),
    "slippers": ((0.28, 0.2, 0.08), "floor"),
    "rug": ((1.6, 1.1, 0.02), "floor"),
    "floor lamp": ((0.35, 0.35, 1.6), "floor"),
    "desk lamp": ((0.2, 0.15, 0.45), "on_top"),
    "storage box": ((0.45, 0.3, 0.25), "on_top"),
    "tissue": ((0.2, 0.1, 0.08), "on_top"),
    "keys": ((0.08, 0.04, 0.02), "on_top"),
    "wallet": ((0.11, 0.09, 0.02), "on_top"),
    "glasses case": ((0.16, 0.06, 0.05), "on_top"),
    "magazine": ((0.28, 0.21, 0.01), "on_top"),
    "folder": ((0.31, 0.24, 0.02), "on_top"),
    "stapler": ((0.15, 0.05, 0.06), "on_top"),
    "tape dispenser": ((0.12, 0.06, 0.07), "on_top"),
    "router": ((0.2, 0.15, 0.04), "on_top"),
    "webcam": ((0.08, 0.05, 0.05), "on_top"),
    "toy": ((0.2, 0.15, 0.15), "floor"),
    "umbrella": ((0.9, 0.1, 0.1), "floor"),
    "hanger": ((0.4, 0.02, 0.2), "wall"),
    "air vent": ((0.3, 0.02, 0.2), "wall"),
}


def _round(xs: tuple[float, ...]) -> list[float]:
    return [round(float(x), 3) for x in xs]


def build(tsv: Path) -> dict:
    """Read the label map and return the vocabulary dict written to JSON."""
    rows = list(csv.DictReader(tsv.open(encoding="utf-8"), delimiter="\t"))
    count: Counter[str] = Counter()
    raw: dict[str, list[str]] = defaultdict(list)
    nyu: dict[str, str] = {}
    for r in rows:
        c = r["category"].strip()
        if not c or r["nyu40class"] in SKIP_NYU:
            continue
        count[c] += int(r["count"])
        name = r["raw_category"].strip()
        if name and name != c and name not in raw[c]:
            raw[c].append(name)
        nyu[c] = r["nyu40class"]
    by_nyu: dict[str, list[str]] = defaultdict(list)
    for c in count:
        by_nyu[nyu[c]].append(c)
    cats = []
    for c, n in sorted(count.items(), key=lambda kv: (-kv[1], kv[0])):
        cls = nyu[c]
        if c in PRIORS:
            size, place, wall_z = PRIORS[c]
        else:
            size = NYU_FALLBACK.get(cls, NYU_FALLBACK["otherprop"])
            if cls in WALL_NYU or any(w in c for w in WALL_WORDS):
                place, wall_z = "wall", WALL_Z.get(cls, 1.4)
            elif cls in FLOOR_NYU or any(w in c for w in FLOOR_WORDS):
                place, wall_z = "floor", 0.0
            else:
                place, wall_z = "on_top", 0.0
            if place == "wall" and cls not in WALL_NYU:
                size = (size[0], min(size[1], 0.1), size[2])
        family = (
            [] if cls.startswith("other") else sorted(f for f in by_nyu[cls] if f != c)
        )
        movable = place == "on_top" or (place == "floor" and max(size) < 1.2)
        cats.append(
            {
                "name": c,
                "count": n,
                "nyu40": cls,
                "raw": raw[c],
                "family": family,
                "size": _round(size),
                "placement": place,
                "wall_z": round(float(wall_z), 3),
                "support": c in SUPPORTS,
                "movable": bool(movable),
            }
        )
    extra = [
        {"name": k, "size": _round(v[0]), "placement": v[1]}
        for k, v in sorted(EXTRA.items())
    ]
    return {
        "source": "derived from ScanNet v2 scannetv2-labels.combined.tsv "
        "(categories, counts, raw names); sizes and placements are priors",
        "categories": cats,
        "colours": COLOURS,
        "size_words": SIZES,
        "extra_objects": extra,
    }


def main(argv: list[str] | None = None) -> None:
    """Write the vocabulary JSON (sorted keys, stable bytes)."""
    argv = sys.argv[1:] if argv is None else argv
    tsv = Path(argv[0]) if argv else TSV
    out = Path(argv[1]) if len(argv) > 1 else OUT
    vocab = build(tsv)
    out.write_text(json.dumps(vocab, indent=1, sort_keys=True) + "\n")
    print(f"{len(vocab['categories'])} categories -> {out}")


if __name__ == "__main__":
    main()
