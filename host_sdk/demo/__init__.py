"""`mocap-rig demo`: the whole rig on the simulated hardware, stage by stage, composing the library.

``run_demo(DemoOptions(...))`` -> ``DemoResult`` (figures, files, per-stage times); ``report``
writes DIR/report.html with its PNG plots.
"""

from .pipeline import DemoError, DemoOptions, DemoResult, run_demo

__all__ = ["DemoError", "DemoOptions", "DemoResult", "run_demo"]
