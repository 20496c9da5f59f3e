"""Animation: skeletons, the Motion type, skeleton solving (IK), footskate cleanup and splicing.

``Skeleton`` (hierarchy, rest offsets in metres, rotation orders, joint limits) and ``Motion``
(skeleton, root translation, joint rotations, frame time) are what this layer hands on; BVH
files come in through ``host_sdk.io.bvh`` and go out through ``host_sdk.io.bvh_write``.
"""

from .errors import AnimationError
from .motion import Motion
from .skeleton import Skeleton

__all__ = ["AnimationError", "Motion", "Skeleton"]
