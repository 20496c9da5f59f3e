"""Take recording, rig files and motion export (C3D, TRC, BVH, CSV)."""
