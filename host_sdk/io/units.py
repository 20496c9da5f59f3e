"""Length units of motion files: what a user types after ``--units`` and what a BVH implies.

Inside the SDK every length is in metres. A file's unit is given as metres per file unit:
C3D and TRC say theirs in the header (``mm`` most often); BVH says nothing, so every command
that reads one takes ``--units`` and otherwise infers the unit from the skeleton's size.

Inference: the rest pose (every channel zero) of a human skeleton stands upright, and the
span of its joints and end sites along its longest axis is the performer's height less the
scalp above the head joint and the sole below the ankle and toe joints: about 1.2–2.0 m for
a standing adult of 1.5–2.0 m (CMU subject 131: 1.37 m). A T-pose's arm span is close to the
height as well, so the longest axis serves either way. Of the units below, the one that puts
the span in that band (nearest its middle, in ratio, when several or none do) is taken.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from ..errors import MocapRigError
from .bvh import Bvh

__all__ = ["CMU_UNIT_M", "UNITS", "UnitsError", "parse_units", "rest_span", "infer_bvh_units", "bvh_units"]

log = logging.getLogger(__name__)

# The ASF length unit of CMU's BVH conversions (cgspeed keep the ASF's ":units length 0.45",
# i.e. 1/0.45 inch), the commonest BVH source there is; metres per file unit.
CMU_UNIT_M = 0.0254 / 0.45

# Metres per file unit.
UNITS: dict[str, float] = {
    "m": 1.0,
    "cm": 0.01,
    "mm": 0.001,
    "in": 0.0254,
    "cmu": CMU_UNIT_M,
}

# The joints' rest span of a standing adult, metres (see the module docstring).
ADULT_SPAN_M = (1.2, 2.0)


class UnitsError(MocapRigError, ValueError):
    """A unit that cannot be used; the message says what was given and what is accepted."""


def parse_units(text: str) -> float:
    """``"m" | "cm" | "mm" | "in" | "cmu" | "0.01"`` -> metres per file unit.

    A bare number is metres per file unit (``0.01`` is centimetres); it must be positive and
    finite.
    """
    key = str(text).strip().lower()
    if key in UNITS:
        return UNITS[key]
    try:
        value = float(key)
    except ValueError:
        raise UnitsError(f"unknown unit {text!r}: use one of {', '.join(UNITS)} "
                         "or a number of metres per file unit (0.01 for centimetres)") from None
    if not (math.isfinite(value) and value > 0):
        raise UnitsError(f"unit scale {text!r} must be a positive, finite number of metres per file unit")
    return value


def rest_span(bvh: Bvh) -> float:
    """The rest pose's extent along its longest axis, in file units (joints and end sites).

    (J joints) -> float. Every channel is taken as zero: each joint sits at its parent plus its
    OFFSET, each end site at its joint plus its offset.
    """
    pos = np.zeros((len(bvh.joints), 3))
    for j, joint in enumerate(bvh.joints):
        pos[j] = joint.offset + (pos[joint.parent] if joint.parent >= 0 else 0.0)
    ends = [pos[j] + joint.end_site for j, joint in enumerate(bvh.joints) if joint.end_site is not None]
    points = np.vstack([pos, *ends]) if ends else pos
    return float(np.max(points.max(axis=0) - points.min(axis=0)))


def _unit_name(metres_per_unit: float) -> str:
    for name, value in UNITS.items():
        if value == metres_per_unit:
            return name
    return f"{metres_per_unit:g} m"


def infer_bvh_units(bvh: Bvh) -> tuple[float, str]:
    """A BVH skeleton -> (metres per file unit, a one-line message saying what was inferred).

    The message names the unit, the rest span in file units and in metres, and that
    ``--units`` overrides it; it says so plainly when no unit gives an adult's size (a child,
    a partial skeleton, an animal), in which case the nearest is still returned.
    """
    span = rest_span(bvh)
    if not span > 0:
        raise UnitsError("cannot infer the BVH's units: its rest pose has no extent (every OFFSET is zero); "
                         "pass --units")
    lo, hi = ADULT_SPAN_M
    mid = math.sqrt(lo * hi)

    def miss(scale: float) -> float:
        # Distance in log-ratio outside the band; inside it, a tie-break by distance to its middle.
        h = span * scale
        out = max(math.log(lo / h), math.log(h / hi), 0.0)
        return out * 1e3 + abs(math.log(h / mid))

    best = min(UNITS.values(), key=miss)
    height = span * best
    name = _unit_name(best)
    if lo <= height <= hi:
        msg = (f"BVH units inferred as {name} ({best:g} m per unit): the rest skeleton spans {span:.4g} units, "
               f"{height:.2f} m, a standing adult's size; pass --units to override")
    else:
        msg = (f"BVH units uncertain: no common unit makes the rest skeleton's span of {span:.4g} units "
               f"an adult's {lo}–{hi} m; assumed {name} ({height:.2f} m); pass --units if that is wrong")
    log.info(msg)
    return best, msg


def bvh_units(bvh: Bvh, units: str | None) -> tuple[float, str | None]:
    """-> (metres per file unit, None) for the units given, else (the inferred unit, the line saying so)."""
    if units is not None:
        return parse_units(units), None
    return infer_bvh_units(bvh)
