"""Splicing: a new clip that follows a keyframed target, cut from library clips and joined smoothly.

The seed's method, in four steps over joint-angle channels (BVH channel values, degrees, the
root's position in file units):

1. Frequency analysis: the dominant period of the target's and the clips' keyed channels
   (the peak of their power spectrum) sets the segment length W (half a period: one step of a
   gait) and the blend length N (a quarter of W, held to 5..20 frames).
2. Matching: every W-frame window of every clip against each W-frame window of the target,
   RMS over the keyed channels; the best few per target window are kept.
3. Path search: dynamic programming through the candidates, the cost the match plus how far
   each join jumps (zero where a clip simply runs on).
4. Joining: at each join the incoming clip m(t) is blended with q(t), a quadratic fitted over
   the N frames before the join (through the last one) and run on past it:
   ``s(t) = f(t) q(t) + (1 − f(t)) m(t)``, ``f(t) = cos²(π t / (2N + 1))`` for t = 0..N,
   so s starts on the old clip's path with its velocity (C¹) and ends on the new clip's.
   At each join the new piece is first turned about the vertical to the old one's heading and
   its root's horizontal position carried on from the old clip.

Keys (``parse_keys``): a text file, ``time`` then ``Joint.Channel`` columns (comma
separated), one key per line, seconds and degrees; an empty cell is no key for that channel.
Between its keys a channel follows a shape-preserving cubic (PCHIP); before its first and after
its last key it holds.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.interpolate import PchipInterpolator
from scipy.spatial.transform import Rotation

from host_sdk.io.bvh import Bvh
from host_sdk.io.inputs import check_input

from .errors import AnimationError
from .motion import continuous_euler

__all__ = ["Keys", "parse_keys", "read_keys", "blend_weight", "join", "dominant_period", "splice",
           "SpliceResult", "channel_names"]

log = logging.getLogger(__name__)

_KEEP = 12  # candidates kept per target window


@dataclass
class Keys:
    """times (K,) s increasing; channels (C,) 'Joint.Channel'; values (K, C) degrees, NaN = no key."""

    times: np.ndarray
    channels: list[str]
    values: np.ndarray

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    def curves(self, frame_time: float) -> np.ndarray:
        """(T, C): every channel at every frame from 0 to the last key."""
        t = np.arange(int(round(self.duration / frame_time)) + 1) * frame_time
        out = np.empty((len(t), len(self.channels)))
        for c in range(len(self.channels)):
            ok = np.isfinite(self.values[:, c])
            tk, vk = self.times[ok], self.values[ok, c]
            out[:, c] = vk[0] if len(tk) == 1 else PchipInterpolator(tk, vk, extrapolate=False)(np.clip(t, tk[0], tk[-1]))
        return out


def parse_keys(text: str, source: str = "<keys>") -> Keys:
    """Keys text (see the module docstring) -> Keys; AnimationError naming the line when malformed."""
    rows = [(n + 1, line.split("#")[0].strip()) for n, line in enumerate(text.splitlines())]
    rows = [(n, line) for n, line in rows if line]
    if not rows:
        raise AnimationError(f"{source}: no keys; the first line names the columns: time, Joint.Channel, ...")
    n0, head = rows[0]
    names = [c.strip() for c in head.split(",")]
    if names[0].lower() != "time" or len(names) < 2 or any("." not in c for c in names[1:]):
        raise AnimationError(f"{source} line {n0}: the header must be 'time, Joint.Channel, ...' "
                             f"(e.g. time, LeftKnee.Xrotation); got {head!r}")
    times, values = [], []
    for n, line in rows[1:]:
        cells = [c.strip() for c in line.split(",")]
        if len(cells) != len(names):
            raise AnimationError(f"{source} line {n}: {len(cells)} cells for {len(names)} columns")
        try:
            times.append(float(cells[0]))
            values.append([float(c) if c else np.nan for c in cells[1:]])
        except ValueError:
            raise AnimationError(f"{source} line {n}: cells must be numbers (seconds, degrees) or empty") from None
    if not times:
        raise AnimationError(f"{source}: a header but no key lines")
    t = np.array(times)
    v = np.array(values, dtype=float)
    if t[0] < 0 or np.any(np.diff(t) <= 0) or not np.all(np.isfinite(t)):
        raise AnimationError(f"{source}: key times must start at 0 s or later and increase line by line")
    empty = [names[1 + c] for c in range(v.shape[1]) if not np.isfinite(v[:, c]).any()]
    if empty:
        raise AnimationError(f"{source}: column {empty[0]} has no key")
    return Keys(t, names[1:], v)


def read_keys(path: str | Path) -> Keys:
    path = Path(path)
    check_input(path, "keys", AnimationError)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise AnimationError(f"cannot read keys file {path}: {getattr(e, 'strerror', None) or e}") from None
    return parse_keys(text, str(path))


def channel_names(bvh: Bvh) -> list[str]:
    return [f"{j.name}.{c}" for j in bvh.joints for c in j.channels]


def blend_weight(t: np.ndarray | float, n: int) -> np.ndarray:
    """The seed's f(t) = cos²(π t / (2N + 1)): 1 at the join, ½ at t = (2N + 1) / 4, 0 at N + ½."""
    return np.cos(np.pi * np.asarray(t, dtype=float) / (2 * n + 1)) ** 2


def join(old: np.ndarray, new: np.ndarray, n: int) -> np.ndarray:
    """(A, C) frames before the join, (B, C) after (B > n, A >= n) -> (B, C) blended frames after it.

    q: per channel, y_last + b τ + c τ² least-squares over the old clip's last n frames
    (τ = −(n−1)..0), run on to τ = t + 1 for the new frames t = 0..n.
    """
    if not 5 <= n <= 20 or len(old) < n or len(new) <= n:
        raise AnimationError(f"join: N = {n} must be 5..20 with at least N frames before and N + 1 after")
    tau = np.arange(-(n - 1), 1, dtype=float)
    y = old[-n:] - old[-1]
    A = np.stack([tau, tau ** 2], axis=1)
    (b, c), *_ = np.linalg.lstsq(A, y, rcond=None)
    t = np.arange(n + 1, dtype=float)
    q = old[-1] + np.outer(t + 1, b) + np.outer((t + 1) ** 2, c)
    f = blend_weight(t, n)[:, None]
    out = new.copy()
    out[:n + 1] = f * q + (1 - f) * new[:n + 1]
    return out


def dominant_period(x: np.ndarray, frame_time: float, lo_hz: float = 0.3, hi_hz: float = 5.0) -> float | None:
    """(T, C) signals -> the period (s) of their strongest common frequency in lo..hi Hz, or None."""
    if len(x) < 8:
        return None
    x = x - x.mean(axis=0)
    power = (np.abs(np.fft.rfft(x * np.hanning(len(x))[:, None], axis=0)) ** 2).sum(axis=1)
    freq = np.fft.rfftfreq(len(x), frame_time)
    band = (freq >= lo_hz) & (freq <= hi_hz)
    if not band.any() or power[band].max() <= 0:
        return None
    return float(1.0 / freq[band][np.argmax(power[band])])


@dataclass
class SpliceResult:
    frames: np.ndarray            # (T, C) channel values
    segments: list[dict] = field(default_factory=list)
    report: dict = field(default_factory=dict)


def _root_rotation(names: list[str]) -> tuple[list[int], str]:
    """Columns and Euler order of the root's rotation channels (the first joint's)."""
    root = names[0].split(".")[0]
    cols = [k for k, nm in enumerate(names) if nm.split(".")[0] == root and nm.endswith("rotation")]
    return cols, "".join(names[k].split(".")[1][0] for k in cols)


def _heading(rot: np.ndarray, up: int) -> np.ndarray:
    """(..., 3, 3) root rotations -> (...,) radians about the up axis of a horizontal rest axis."""
    a, b = (up + 1) % 3, (up + 2) % 3
    f = rot[..., :, a]  # where the rest axis after `up` points
    return np.arctan2(f[..., b], f[..., a])


def _turn(piece: np.ndarray, names: list[str], up: int, horizontal: tuple[int, int], angle: float,
          near: np.ndarray) -> np.ndarray:
    """The piece turned by angle (radians) about the vertical through its first frame's root, its
    root's Euler angles running on from near (C,), the frame the piece follows."""
    cols, order = _root_rotation(names)
    if len(cols) != 3:
        return piece
    axis = np.zeros(3)
    axis[up] = 1.0
    turn = Rotation.from_rotvec(axis * angle)
    rot = turn * Rotation.from_euler(order, piece[:, cols], degrees=True)
    out = piece.copy()
    out[:, cols] = continuous_euler(rot.as_matrix(), order, start=near[cols])
    h = list(horizontal)
    d = np.zeros((len(piece), 3))
    d[:, h] = piece[:, h] - piece[0, h]
    out[:, h] = piece[0, h] + turn.apply(d)[:, h]
    return out


def splice(clips: list[np.ndarray], names: list[str], frame_time: float, keys: Keys,
           root_xz: tuple[int, int] = (0, 2), up: int = 1, jump_weight: float = 1.0) -> SpliceResult:
    """clips: (F_c, C) continuous channel values (same hierarchy, frame time); names (C,)
    'Joint.Channel'; keys over some of those channels -> the spliced (T, C) channels.

    root_xz: columns of the root's horizontal position, carried on across joins; up: the
    vertical axis, about which each new piece is turned to carry on the old one's heading.
    """
    missing = [k for k in keys.channels if k not in names]
    if missing:
        raise AnimationError(f"target channel {missing[0]} is not in the clips; they have e.g. "
                             f"{', '.join(names[3:9])}")
    cols = [names.index(k) for k in keys.channels]
    target = keys.curves(frame_time)
    T = len(target)
    feats = [c[:, cols] for c in clips]
    period = dominant_period(target, frame_time) or dominant_period(np.concatenate(feats), frame_time) or 1.0
    W = int(np.clip(round(period / 2 / frame_time), 12, max(12, min(len(c) for c in clips) - 1)))
    N = int(np.clip(round(W / 4), 5, 20))
    W = max(W, N + 1)
    if any(len(c) < W + 1 for c in clips):
        raise AnimationError(f"every clip needs more than {W} frames (half the motion's period)")
    # Candidates: every window start of every clip.
    owner = np.concatenate([np.full(len(c) - W + 1, i) for i, c in enumerate(clips)])
    start = np.concatenate([np.arange(len(c) - W + 1) for c in clips])
    wins = np.concatenate([np.lib.stride_tricks.sliding_window_view(f, W, axis=0) for f in feats])  # (S, K, W)
    n_win = int(np.ceil(T / W))
    cand, cost = [], []
    for i in range(n_win):
        seg = target[i * W:(i + 1) * W].T  # (K, w)
        w = seg.shape[1]
        d = np.sqrt(np.mean((wins[:, :, :w] - seg[None]) ** 2, axis=(1, 2)))
        best = np.argsort(d)[:_KEEP]
        cand.append(best)
        cost.append(d[best])
    # Path search (Viterbi): match cost + jump at each join, no jump where a clip runs on.
    rot = [k for k, nm in enumerate(names) if nm.endswith("rotation")]
    acc = cost[0].copy()
    back = []
    for i in range(1, n_win):
        a, b = cand[i - 1], cand[i]
        runs_on = (owner[a][:, None] == owner[b][None, :]) & (start[a][:, None] + W == start[b][None, :])
        end = np.stack([clips[owner[k]][start[k] + W - 1, rot] for k in a])
        beg = np.stack([clips[owner[k]][start[k], rot] for k in b])
        jump = np.sqrt(np.mean((end[:, None, :] - beg[None, :, :]) ** 2, axis=2))
        total = acc[:, None] + jump_weight * np.where(runs_on, 0.0, jump)
        back.append(np.argmin(total, axis=0))
        acc = total[back[-1], np.arange(len(b))] + cost[i]
    path = [int(np.argmin(acc))]
    for bk in reversed(back):
        path.append(int(bk[path[-1]]))
    path.reverse()
    chosen = [cand[i][k] for i, k in enumerate(path)]
    # Joining.
    out = np.empty((T, len(names)))
    segments: list[dict] = []
    joins: list[int] = []
    h = list(root_xz)
    rcols, order = _root_rotation(names)
    for i, k in enumerate(chosen):
        a = i * W
        w = min(W, T - a)
        clip, s = int(owner[k]), int(start[k])
        if 0 < i and w <= N and segments[-1]["start"] + W + w <= len(clips[segments[-1]["clip"]]):
            # A tail too short to blend into: the previous clip runs on instead.
            clip, s = segments[-1]["clip"], segments[-1]["start"] + W
        runs_on = i > 0 and segments[-1]["clip"] == clip and segments[-1]["start"] + W == s
        turn = segments[-1]["turn"] if runs_on else 0.0
        if i > 0 and not runs_on and len(rcols) == 3:
            was, now = (Rotation.from_euler(order, x[rcols], degrees=True).as_matrix()
                        for x in (out[a - 1], clips[clip][s]))
            turn = float(_heading(was, up) - _heading(now, up))
        # The piece with the frame before it when the clip runs on (so that it turns and moves on
        # from where the output is), W > N so there are always N + 1 frames to blend into.
        first = s - 1 if runs_on else s
        piece = _turn(clips[clip][first:s + max(w, N + 1)].copy(), names, up, root_xz, turn,
                      out[a - 1] if i > 0 else clips[clip][s])
        if runs_on:
            piece = piece[1:] + np.where(np.isin(np.arange(len(names)), h), out[a - 1] - piece[0], 0.0)
        elif i > 0:
            # Carry the root's horizontal position on, then blend from the old path into the new clip.
            step = out[a - 1, h] - out[a - 2, h]
            piece[:, h] += out[a - 1, h] + step - piece[0, h]
            piece = join(out[:a], piece, N)
            joins.append(a)
        out[a:a + w] = piece[:w]
        segments.append({"clip": clip, "start": s, "frames": w, "at": a, "turn_deg": float(np.degrees(turn)),
                         "turn": turn, "match_rms_deg": float(cost[i][path[i]])})
    for sg in segments:
        del sg["turn"]
    err = np.sqrt(np.mean((out[:, cols] - target) ** 2))
    report = {"frames": T, "segment_frames": W, "blend_frames": N, "period_s": period,
              "segments": len(segments), "joins": joins, "target_rms_deg": float(err)}
    log.info("splice: %d frames from %d segments of %d frames, %d joins blended over %d frames; "
             "target RMS %.2f deg", T, len(segments), W, len(joins), N, err)
    return SpliceResult(out, segments, report)
