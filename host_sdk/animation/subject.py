"""The skeleton and solve marker set of a recon marker set (the subject the markers are worn by).

A recon ``MarkerSet`` (host_sdk.recon.markerset) gives each segment's joint and each marker's
position in one reference pose (Z up, metres); the skeleton solve wants a joint hierarchy with
rest offsets and each marker's offset in its segment's frame. The reference pose is the rest
pose, so both follow by subtraction. Footskate cleanup needs a toe joint below each ankle: a
segment carrying a toe marker (``*TOE``) gets one there, carrying no marker of its own.
"""

from __future__ import annotations

import numpy as np

from host_sdk.recon.markerset import MarkerSet

from .skeleton import Skeleton
from .solve import MarkerSet as SolveMarkerSet
from .solve import Z_UP_TO_Y_UP

__all__ = ["subject_from_markerset"]

# Euler order of every joint; no limits are set: the solver's pull towards the previous frame holds
# what the markers leave free.
_ORDER = "ZYX"


def subject_from_markerset(ms: MarkerSet) -> tuple[Skeleton, SolveMarkerSet]:
    """recon MarkerSet -> (Skeleton in the BVH convention, Y up, metres; the solve's MarkerSet in
    the skeleton's axes). Solve with ``to_skeleton=Z_UP_TO_Y_UP``: markers arrive Z up."""
    names = list(ms.segments)
    parents = list(ms.parent)
    joints = [np.asarray(j, float) for j in ms.joint]
    for m, label in enumerate(ms.labels):
        if label.upper().endswith("TOE"):
            seg = int(ms.segment_of[m])
            names.append(f"{names[seg]}_toe")
            parents.append(seg)
            joints.append(np.asarray(ms.position[m], float))
    J = len(names)
    world = np.array(joints)
    offsets = np.array([world[j] if parents[j] < 0 else world[j] - world[parents[j]] for j in range(J)])
    end_sites = np.full((J, 3), np.nan)
    limits = np.tile(np.array([-np.inf, np.inf]), (J, 3, 1))
    skeleton = Skeleton(names, np.array(parents), offsets @ Z_UP_TO_Y_UP.T, [_ORDER] * J,
                        end_sites, limits, up=1)
    seg = np.asarray(ms.segment_of, int)
    marker_offsets = (np.asarray(ms.position, float) - world[seg]) @ Z_UP_TO_Y_UP.T
    return skeleton, SolveMarkerSet(list(ms.labels), seg, marker_offsets)
