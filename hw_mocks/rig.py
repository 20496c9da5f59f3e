"""The simulated rig: one mock trigger board and N mock cameras wired to its strobe line.

    rig = SimRig.from_spec("sim:cameras=8,rate=240", faults=["drop:cam=2,rate=0.05"])
    board = TriggerBoard.open(rig.board_url)          # a real pty, as for a real board
    cam = open_camera("sim://cam0", rig=rig)

The cameras deliver no image, or what ``render`` draws (the LED panel for sync-test). With a
scene (``SimRig(scene=Scene.default())`` or ``sim:scene=walk``) every camera films it through its
own ``CameraModel`` (``rig.camera_models``, a ring round the volume unless given) at the model's
resolution; strobe k of a run exposes scene time k x period (+ trigger delay); a ``render``
given as well is laid into the top-left corner (the panel beside the markers).
Spec option scene: walk (procedural walker + L-frame), wand (wand take + L-frame), sweep (an
operator sweeping the whole studio with the wand + L-frame), or the
path of a .bvh file (markers on that take). A 1280x800 scene frame costs ~1.5 ms of one core
(hw_mocks.scene_render), so 8 cameras at 120 Hz fall behind on a small machine: their frames
arrive late (stamped with their modelled times); render big takes offline with render_take.

Fault specs (``--fault`` on the CLI):
    drop:cam=I,rate=R        camera I loses a fraction R of its frames
    slip:cam=I,frames=K      camera I's frame numbering jumps by K (after 100 frames)
    freerun:cam=I,hz=F       camera I ignores the trigger and runs at F Hz
    delay:cam=I,us=D         camera I exposes D µs later than the others
    host-latency:ms=M        every camera's frames reach the host M ms late for 0.5 s
    board-drift:ppm=P        the board's clock runs P ppm fast against the host
    camera-drift:ppm=P       every camera's device clock runs P ppm fast against the board's
"""

from __future__ import annotations

import itertools
import logging
import math
import random
import threading
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from firmware_proto.errors import MocapRigError
from host_sdk.cameras.base import CameraError
from hw_mocks.board import MockTriggerBoard
from hw_mocks.cameras import CameraSim, FrameScheduler, MockCamera, Renderer
from hw_mocks.faults import device_ppm_against_board

if TYPE_CHECKING:  # the scene machinery loads only for rigs that film a scene
    from hw_mocks.render import Sensor

log = logging.getLogger(__name__)

_current: "SimRig | None" = None
_RIG_NUMBERS = itertools.count(1)
_current_lock = threading.Lock()


class RigSpecError(MocapRigError, ValueError):
    """A sim rig or fault spec that cannot be parsed."""


@dataclass
class Fault:
    kind: str
    params: dict = field(default_factory=dict)

    @property
    def camera(self) -> int | None:
        return self.params.get("cam")


_FAULTS = {
    "drop": {"cam": int, "rate": float},
    "slip": {"cam": int, "frames": int},
    "freerun": {"cam": int, "hz": float},
    "delay": {"cam": int, "us": float},
    "host-latency": {"ms": float},
    "board-drift": {"ppm": float},
    "camera-drift": {"ppm": float},
}


def _parse_options(rest: str, schema: dict, what: str) -> dict:
    """'a=1,b=2' -> {a: schema[a]('1'), ...}; raises RigSpecError naming what is wrong."""
    params = {}
    for item in filter(None, rest.split(",")):
        key, eq, value = item.partition("=")
        if not eq or key not in schema:
            raise RigSpecError(f"{what} takes {', '.join(f'{k}=' for k in schema)}; got {item!r}")
        try:
            params[key] = schema[key](value)
        except ValueError:
            raise RigSpecError(f"{what}: {key}={value!r} is not a number of type {schema[key].__name__}") from None
    return params


def parse_fault(text: str) -> Fault:
    """'drop:cam=2,rate=0.05' -> Fault; raises RigSpecError naming what is wrong."""
    kind, _, rest = text.partition(":")
    schema = _FAULTS.get(kind)
    if schema is None:
        raise RigSpecError(f"unknown fault {kind!r} in {text!r}; known: {', '.join(_FAULTS)}")
    params = _parse_options(rest, schema, f"fault {kind}")
    missing = set(schema) - set(params)
    if missing:
        raise RigSpecError(f"fault {kind} needs {', '.join(sorted(missing))} (e.g. {kind}:{','.join(f'{k}=1' for k in schema)})")
    for key, value in params.items():
        low, high, rule = _FAULT_RANGES.get((kind, key), _FAULT_RANGES.get((None, key), (None, None, "")))
        if not (math.isfinite(value) and (low is None or value > low or (rule.startswith("at least") and value == low))
                and (high is None or value <= high)):
            raise RigSpecError(f"fault {text!r}: {key}={value:g} must be {rule}")
    return Fault(kind, params)


# (low, high, the rule in words); a rule "at least" includes low, "above" excludes it
_FAULT_RANGES = {
    (None, "cam"): (0, None, "at least 0 (a camera index)"),
    ("drop", "rate"): (0, 1, "at least 0 and at most 1 (a fraction of frames)"),
    ("freerun", "hz"): (0, 2000, "above 0 and at most 2000 Hz"),
    ("delay", "us"): (0, None, "at least 0 µs"),
    ("host-latency", "ms"): (0, None, "at least 0 ms"),
    (None, "ppm"): (-1e5, 1e5, "above -100000 and at most 100000 ppm"),
}


def parse_rig_spec(spec: str) -> dict:
    """'sim' or 'sim:cameras=8,rate=240' -> options."""
    head, _, rest = spec.partition(":")
    if head != "sim":
        raise RigSpecError(f"{spec!r} is not a simulated rig spec (sim or sim:cameras=N,rate=HZ)")
    return _parse_options(rest, {"cameras": int, "rate": float, "seed": int, "exposure_us": float, "scene": str},
                          "sim rig")


def scene_from_name(name: str, seed: int = 0):
    """'walk', 'wand', 'sweep' or a .bvh path -> hw_mocks.scene.Scene; RigSpecError for anything else."""
    from hw_mocks.scene import Scene  # numpy-heavy: only for rigs that film a scene

    if name == "walk":
        return Scene.default(seed=seed)
    if name == "wand":
        return Scene.calibration(seed=seed)
    if name == "sweep":
        return Scene.sweep(seed=seed)
    if name.lower().endswith(".bvh"):
        return Scene.default(bvh=name, seed=seed)
    raise RigSpecError(f"sim rig scene={name!r}: use walk, wand, sweep or the path of a .bvh file")


DEFAULT_CAMERAS = 4
DEFAULT_SEED = 0


def _check_cameras(cameras: int) -> None:
    if not 1 <= cameras <= 64:
        raise RigSpecError(f"a sim rig has 1..64 cameras, not {cameras}")


def camera_layout(spec: str = "sim", cameras: int | None = None, seed: int | None = None) -> list:
    """The CameraModels a SimRig of this spec films its scene through, with SimRig's defaults.

    cameras and seed, when given, override the spec's (as --cameras and --seed do).
    """
    from hw_mocks.scene import ring_layout

    opts = parse_rig_spec(spec)
    n = opts.get("cameras", DEFAULT_CAMERAS) if cameras is None else cameras
    _check_cameras(n)
    return ring_layout(n, seed=opts.get("seed", DEFAULT_SEED) if seed is None else seed)


class SimRig:
    """A running simulated rig. Closing it stops the board and every camera."""

    def __init__(self, cameras: int = DEFAULT_CAMERAS, rate: float = 240.0, seed: int = DEFAULT_SEED,
                 exposure_us: float = 500.0,
                 faults: list[Fault] | None = None, render: Renderer | None = None, board_jitter_us: float = 5.0,
                 scene=None, camera_models: list | None = None, sensor: Sensor | None = None, blur: bool = True):
        _check_cameras(cameras)
        if not 0 < rate <= 2000:
            raise RigSpecError(f"sim rig rate {rate} Hz is outside 0..2000 Hz")
        self.rate = rate
        self.seed = seed
        # The scene and its cameras first: a bad one must fail before the board's threads start.
        self.scene = scene_from_name(scene, seed) if isinstance(scene, str) else scene
        self.camera_models = None
        if self.scene is not None:
            from hw_mocks.scene import ring_layout

            models = list(camera_models) if camera_models is not None else ring_layout(cameras, seed=seed)
            if len(models) != cameras:
                raise RigSpecError(f"{len(models)} camera models for a rig of {cameras} cameras")
            self.camera_models = models
        self.faults = list(faults or [])
        for f in self.faults:
            if f.camera is not None and not 0 <= f.camera < cameras:
                raise RigSpecError(f"fault {f.kind} names camera {f.camera}; this rig has cameras 0..{cameras - 1}")
        ppm = sum(f.params["ppm"] for f in self.faults if f.kind == "board-drift")
        # An id of its own: its cameras name it, and a capture with another board is refused.
        self.board = MockTriggerBoard(ppm=ppm, jitter_us=board_jitter_us, seed=seed,
                                      board_id=f"sim-rig-{next(_RIG_NUMBERS)}")
        self.board_url = "serial://" + self.board.open_pty()
        self.epoch_host_ns = time.monotonic_ns()
        rng = random.Random(f"rig-{seed}")
        self.sims = []
        for i in range(cameras):
            self.sims.append(CameraSim(
                name=f"cam{i}", exposure_us=exposure_us, seed=seed,
                trigger_delay_us=20.0 + rng.uniform(-2, 2),  # one sensor model: small spread
                device_ppm=rng.uniform(-30, 30),
                # Device clocks start anywhere, the first one 2 s before a 32-bit wrap.
                device_offset_us=(1 << 32) - 2_000_000 if i == 0 else rng.randrange(1 << 32)))
        self._apply_faults()
        self._period_ns = round(1e9 / rate)
        renders = {s.name: render for s in self.sims}
        if self.scene is not None:
            renders = self._scene_renderers(sensor, render, blur)
        self._scheduler = FrameScheduler()
        self._cameras = {s.name: MockCamera(s, self.board, self.period_ns, renders[s.name], self.epoch_host_ns,
                                            scheduler=self._scheduler) for s in self.sims}
        global _current
        with _current_lock:
            _current = self

    def _scene_renderers(self, sensor, panel, blur) -> dict:
        from hw_mocks.scene_render import SceneRenderer

        renders = {}
        for s, model in zip(self.sims, self.camera_models):
            s.width, s.height = model.size
            renders[s.name] = SceneRenderer(self.scene, model, sensor, panel=panel, blur=blur, seed=self.seed)
        return renders

    def view_truth(self, name: str, k: int):
        """Ground truth (hw_mocks.scene_render.ViewTruth) of camera name's exposure on strobe k."""
        if self.scene is None:
            raise RigSpecError("this sim rig films no scene; start it with scene=... (or sim:scene=walk)")
        from hw_mocks.scene_render import view_truth

        cam = self.camera(name)
        delay_ns = round(cam.sim.trigger_delay_us * 1000)
        t0, t1 = cam.render.exposure_times(k, delay_ns, delay_ns + round(cam.sim.exposure_us * 1000),
                                            self.period_ns())
        return view_truth(cam.render.camera, self.scene, t0, t1, blur=cam.render.blur,
                          optics=cam.render.optics, seed=self.seed)[0]

    @classmethod
    def from_spec(cls, spec: str, faults: list[str] = (), **kw) -> "SimRig":
        opts = parse_rig_spec(spec)
        opts.update(kw)
        return cls(faults=[parse_fault(f) for f in faults], **opts)

    def _apply_faults(self) -> None:
        for f in self.faults:
            p = f.params
            if f.kind == "drop":
                self.sims[p["cam"]].drop_rate = p["rate"]
            elif f.kind == "slip":
                self.sims[p["cam"]].slip_frames = p["frames"]
            elif f.kind == "freerun":
                self.sims[p["cam"]].freerun_hz = p["hz"]
            elif f.kind == "delay":
                self.sims[p["cam"]].trigger_delay_us += p["us"]
            elif f.kind == "camera-drift":
                for s in self.sims:
                    s.device_ppm = device_ppm_against_board(self.board.clock.ppm, p["ppm"])
            elif f.kind == "host-latency":
                t0 = time.monotonic_ns() + 1_500_000_000  # a stall 1.5 s into the run, for 0.5 s
                for s in self.sims:
                    s.stalls.append((t0, t0 + 500_000_000, p["ms"]))

    def period_ns(self) -> int:
        """The strobe period the board runs at (what the host configured, else the rig's rate)."""
        cfg = self.board.core.config
        return cfg["period_ns"] if cfg else self._period_ns

    @property
    def camera_names(self) -> list[str]:
        return [s.name for s in self.sims]

    def camera(self, name: str) -> MockCamera:
        try:
            return self._cameras[name]
        except KeyError:
            raise CameraError(f"sim://{name}: no such camera; this rig has {', '.join(self._cameras)}") from None

    def close(self) -> None:
        global _current
        for cam in self._cameras.values():
            cam.close()
        self._scheduler.close()
        self.board.close()
        with _current_lock:
            if _current is self:
                _current = None

    def __enter__(self) -> "SimRig":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def current_rig() -> SimRig | None:
    """The simulated rig running in this process, if any."""
    return _current
