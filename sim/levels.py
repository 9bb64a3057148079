"""The benchmark levels, fixed before measuring (docs/sim.md lists them; do not soften a level to fit).

A level says how many objects, of which kinds, with which masses, dropped in how many waves. A seed
makes a heap reproducible: `make_heap(level, seed)` returns the same objects and drop poses each time.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from sim.objects import (
    YCB_NOVEL,
    YCB_OBJECTS,
    ObjectSpec,
    make_bottle,
    make_box,
    make_compound,
    make_cylinder,
    make_sphere,
    make_ycb,
)

LevelName = Literal["easy", "medium", "hard"]
LEVELS: tuple[LevelName, ...] = ("easy", "medium", "hard")


@dataclass(frozen=True)
class Level:
    """One level of the paper's Table I."""

    name: LevelName
    count: tuple[int, int]
    """Object count drawn uniformly in [lo, hi]."""
    waves: int
    """Objects are dropped in this many waves, each settling before the next."""
    mass_kg: tuple[float, float]
    mix: dict[str, float]
    """Kind -> probability: box, flat, can, ball, bottle, toy (irregular compound), ycb, ycb_novel."""
    heavy_top: int = 0
    """This many heavy items (0.8-1.0 kg boxes and slabs) in the last wave: heavy items lying on others."""
    layout: Literal["grid", "drop"] = "drop"
    """grid: one layer placed on a jittered grid (no overlap); drop: random poses above the bin."""


LEVEL_DEFS: dict[LevelName, Level] = {
    "easy": Level(
        "easy",
        (9, 10),
        1,
        (0.1, 0.3),
        {"box": 0.45, "can": 0.3, "ball": 0.25},
        layout="grid",
    ),
    "medium": Level(
        "medium",
        (19, 21),
        2,
        (0.1, 0.5),
        {"box": 0.25, "can": 0.15, "ball": 0.1, "bottle": 0.1, "ycb": 0.4},
    ),
    "hard": Level(
        "hard",
        (25, 40),
        3,
        (0.3, 1.0),
        {"box": 0.1, "flat": 0.15, "can": 0.05, "bottle": 0.05, "toy": 0.25, "ycb": 0.25, "ycb_novel": 0.15},
        heavy_top=3,
    ),
}


def level_def(name: str) -> Level:
    """The level called `name`. Raises ValueError naming the choices."""
    if name not in LEVEL_DEFS:
        raise ValueError(f"unknown level {name!r}: choose one of {', '.join(LEVELS)}")
    return LEVEL_DEFS[name]  # type: ignore[index]


def make_heap(level: str, seed: int, count: int | None = None) -> list[tuple[ObjectSpec, int]]:
    """The objects of one heap with the wave each is dropped in, [(spec, wave)], reproducible from `seed`."""
    lv = level_def(level)
    rng = np.random.default_rng([seed, LEVELS.index(lv.name)])
    n = count if count is not None else int(rng.integers(lv.count[0], lv.count[1] + 1))
    kinds = list(lv.mix)
    p = np.array([lv.mix[k] for k in kinds])
    ycb_known = [k for k in YCB_OBJECTS if k not in YCB_NOVEL]
    out: list[tuple[ObjectSpec, int]] = []
    n_regular = n - lv.heavy_top
    for i in range(n_regular):
        kind = kinds[int(rng.choice(len(kinds), p=p / p.sum()))]
        wave = min(lv.waves - 1, i * lv.waves // max(1, n_regular))
        out.append((make_object(kind, rng, lv.mass_kg, ycb_known), wave))
    for _ in range(lv.heavy_top):
        spec = make_box(rng, (0.8, 1.0), flat=bool(rng.random() < 0.5))
        spec.name = "heavy " + spec.name
        out.append((spec, lv.waves - 1))
    return out


def make_object(
    kind: str, rng: np.random.Generator, mass: tuple[float, float], ycb_known: list[str]
) -> ObjectSpec:
    """One seeded object of a family ("box", "flat", "can", "ball", "bottle", "toy", "ycb" drawn from
    `ycb_known`, "ycb_novel"), its mass drawn from `mass` (kg)."""
    if kind == "box":
        return make_box(rng, mass)
    if kind == "flat":
        return make_box(rng, mass, flat=True)
    if kind == "can":
        return make_cylinder(rng, mass)
    if kind == "ball":
        return make_sphere(rng, mass)
    if kind == "bottle":
        return make_bottle(rng, mass)
    if kind == "toy":
        return make_compound(rng, mass)
    if kind == "ycb":
        return make_ycb(ycb_known[int(rng.integers(len(ycb_known)))], rng, mass)
    if kind == "ycb_novel":
        return make_ycb(YCB_NOVEL[int(rng.integers(len(YCB_NOVEL)))], rng, mass)
    raise ValueError(f"unknown object kind {kind!r}")
