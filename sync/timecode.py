"""Decode the LED timecode panel: which strobe a frame saw, and when it exposed.

``TimecodeDecoder(period_ns).read(image)`` turns one camera image of the panel
(``firmware_proto.timecode``) into a ``TimecodeReading``:

- ``seq``: the strobe sequence number the code LEDs showed, mod 256 (Gray code + parity).
  A code LED that is neither clearly on nor clearly off (its light between ``tau`` and
  ``1 - tau`` of the always-on reference) means the exposure straddled a strobe edge: the
  frame is then *invalid*, and ``seq`` names the earlier of the two strobes. A valid frame's
  ``seq`` is the code shown for more than ``1 - tau`` of its exposure.
- ``start_us``, ``end_us``: the exposure window relative to strobe ``seq``'s edge, in µs.

Method. ``sync.panel.measure`` gives each LED's light L_j in DN. With black offset δ, light
per ns g and the exposure [a, b], L_j = δ + g·on_j(a, b), where on_j is the LED's lit time
inside [a, b] (``firmware_proto.timecode.on_intervals``). Once the phase steps n_a ∋ a and
n_b ∋ b are fixed this is linear in (δ, x, y, g) with x = g·(end of step n_a − a) and
y = g·(b − start of step n_b), so each hypothesis (n_a, n_b) is one weighted least-squares
solve. The first guesses are gain-free: the phase LEDs' light as fractions of the reference
LED, matched against every window of whole steps in a period (a table built once per
period); a fine grid in (a, b) around each guess, scored with δ and g fitted, finds the
cell, and that cell's solve gives the window. g (and so the length) is only in the data when
the exposure's light falls in three steps or more: light in one or two steps is explained as
well by a shorter window across the same boundary, so such frames need ``exposure_hint_us``.
Precision is about σ_L / g: the noise of one LED's light over the light per µs. The stated
sigmas are those of the chosen cell's solve; near-equal neighbouring cells make the tails
of the real error somewhat wider (about 5 % of errors beyond 3 sigma).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from firmware_proto import timecode as TC

from .clock import unwrap
from .errors import SyncError
from .panel import LedLevels, PixelLayout, levels_batch, measure, measure_batch

log = logging.getLogger(__name__)

__all__ = ["TimecodeReading", "TimecodeDecoder", "decode", "unwrap_codes", "code_offsets", "unwrap_sequence"]

_PHASE = np.arange(TC.PHASE0, TC.CODE0)
_CODE = np.arange(TC.CODE0, TC.PARITY)
_PERIODS = (-1, 0, 1, 2)  # the fit's timeline: one period before strobe seq to two after


@dataclass(frozen=True)
class TimecodeReading:
    """What one image of the panel says. Times in µs relative to strobe ``seq``'s edge.

    seq: code shown, mod 256 (the earlier strobe when straddle); -1 when unreadable.
    valid: the code is unambiguous and consistent (parity, phase); use seq only if valid.
    start_us, end_us: the exposure window (NaN when the panel cannot locate it).
    start_sigma_us, end_sigma_us: their 1-sigma uncertainties from the fit.
    straddle: the exposure saw two consecutive codes.
    full_scale_dn: light of the always-on reference LED above black.
    chi2: reduced chi-square of the phase fit (≈ 1 when the image fits the model).
    reason: why not valid, or why the times are missing ("" when all is well).
    """

    seq: int
    valid: bool
    start_us: float
    end_us: float
    start_sigma_us: float = math.nan
    end_sigma_us: float = math.nan
    straddle: bool = False
    full_scale_dn: float = math.nan
    chi2: float = math.nan
    reason: str = ""

    def as_tuple(self) -> tuple[int, bool, float, float]:
        """(code, valid, start_us, end_us): the shape host_sdk.sync_capture's decoder returns."""
        return (self.seq, self.valid, self.start_us, self.end_us)


@dataclass
class _Fit:
    start_ns: float
    end_ns: float
    start_sigma_ns: float
    end_sigma_ns: float
    chi2: float
    note: str = ""


class TimecodeDecoder:
    """Decoder for one strobe period and one panel layout (tables are built once).

    period_ns: the strobe period the board was configured with. layout: where the panel is
    in the image. sys_hz: the board clock (INFO clock_hz). gains: (N,) relative brightness
    of each LED (1 = the reference), for a panel whose LEDs are not matched; default all 1.
    tau: code LED threshold as a fraction of full scale. min_full_scale_dn: dimmer reference
    LEDs mean the panel is not (well) visible. exposure_hint_us: the camera's exposure time,
    used only when an exposure's light falls in two phase steps or fewer. max_chi2: a worse phase fit
    leaves the times NaN. zero_offset_ns: delay of the strobe line the panel follows after
    the strobe instant (that line's CONFIGURE delay; 0 when all delays are 0).
    """

    def __init__(self, period_ns: int, layout: PixelLayout = PixelLayout(), *, sys_hz: int = TC.DEFAULT_SYS_HZ,
                 gains=None, tau: float = 0.25, min_full_scale_dn: float = 10.0,
                 exposure_hint_us: float | None = None, max_chi2: float = 25.0, zero_offset_ns: float = 0.0) -> None:
        if layout.n_leds != TC.N_LEDS:
            raise SyncError(f"panel layout has {layout.n_leds} LEDs, the timecode panel {TC.N_LEDS}")
        if not 0.05 <= tau <= 0.45:
            raise SyncError(f"tau={tau} must be in 0.05..0.45 (fraction of full scale that counts as on/off)")
        try:
            bounds = np.array(TC.phase_boundaries_ns(int(period_ns), int(sys_hz)), dtype=float)
        except ValueError as exc:
            raise SyncError(f"timecode decoder: {exc}") from None
        self.period_ns = int(period_ns)
        self.layout = layout
        self.sys_hz = int(sys_hz)
        self.gains = np.ones(TC.N_LEDS) if gains is None else np.asarray(gains, dtype=float)
        if self.gains.shape != (TC.N_LEDS,) or np.any(self.gains <= 0):
            raise SyncError(f"gains must be {TC.N_LEDS} positive numbers, got {gains!r}")
        self.tau = float(tau)
        self.min_full_scale_dn = float(min_full_scale_dn)
        self.exposure_hint_ns = None if exposure_hint_us is None else float(exposure_hint_us) * 1e3
        self.max_chi2 = float(max_chi2)
        self.zero_offset_ns = float(zero_offset_ns)
        T = float(self.period_ns)
        self.step_ns = TC.phase_step_ps(self.period_ns, self.sys_hz) / 1e3
        # Timeline of phase steps over periods -1 .. 2 (relative to strobe seq's edge).
        self.t0 = np.concatenate([p * T + bounds[:-1] for p in _PERIODS] + [[_PERIODS[-1] * T + T]])
        self.steplen = np.diff(self.t0)
        self.period_of = np.repeat(np.array(_PERIODS), TC.PHASE_STEPS)
        step_index = np.tile(np.arange(TC.PHASE_STEPS), len(_PERIODS))
        gray = np.array([TC.phase_pattern(i) for i in range(TC.PHASE_STEPS)])[step_index]
        self.phase_pat = ((gray[:, None] >> np.arange(TC.PHASE_BITS)[None, :]) & 1).astype(float)
        self.phase_cum = _cumulate(self.phase_pat, self.steplen)
        # Every window starting on a step of period 0, of 1 .. 256 steps: its phase LEDs'
        # light fractions, for the gain-free first guess (G*G, 8) and their squared norms.
        G = TC.PHASE_STEPS
        i0 = np.flatnonzero(self.period_of == 0)[0]
        starts = np.repeat(self.t0[i0:i0 + G], G)
        ends = self.t0[i0 + np.add.outer(np.arange(G), np.arange(1, G + 1)).ravel()]
        self._grid_windows = np.stack([starts, ends], axis=1)
        model = self._phase_only(starts, ends) / (ends - starts)[:, None]
        # float32, LED-major: a guess needs no more, and the matrix-vector product is 10x faster.
        self._grid_model = np.ascontiguousarray(model.T, dtype=np.float32)
        self._grid_norm2 = np.sum(model ** 2, axis=1).astype(np.float32)
        self._period_code = np.searchsorted(np.array(_PERIODS), self.period_of)  # timeline step -> period slot
        # The LEDs whose pattern does not depend on the code: references and phase.
        n = len(self.steplen)
        self._base_pat = np.hstack([np.zeros((n, 1)), np.ones((n, 1)), self.phase_pat])
        self._base_cum = _cumulate(self._base_pat, self.steplen)
        self._base_leds = np.array([TC.REF_OFF, TC.REF_ON] + list(_PHASE))
        self._all_leds = np.concatenate([self._base_leds, _CODE, [TC.PARITY]])

    # ------------------------------------------------------------ public

    def __call__(self, image: np.ndarray) -> tuple[int, bool, float, float]:
        """host_sdk.sync_capture's Decoder: image -> (code, valid, start_us, end_us)."""
        return self.read(image).as_tuple()

    def read_batch(self, images) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(F, H, W) images -> (code (F,) int64, valid (F,) bool, start_us (F,), end_us (F,)):
        host_sdk.sync_capture's BatchDecoder. The LED levels of all frames come from one
        product; the fit then runs frame by frame (about 1.5 ms each)."""
        imgs = np.asarray(images)
        if imgs.ndim != 3:
            raise SyncError(f"read_batch takes a stack of images (F, H, W), got shape {imgs.shape}")
        n = len(imgs)
        code = np.full(n, -1, np.int64)
        valid = np.zeros(n, bool)
        start = np.full(n, np.nan)
        end = np.full(n, np.nan)
        for i, lv in enumerate(measure_batch(imgs, self.layout)):
            rd = self.read_levels(lv)
            code[i], valid[i], start[i], end[i] = rd.as_tuple()
        return code, valid, start, end

    def read_codes_batch(self, images) -> tuple[np.ndarray, np.ndarray]:
        """(F, H, W) images -> (code (F,) int64, valid (F,) bool), vectorised, no phase fit.

        Valid only when the panel is lit, every code LED and the parity LED read cleanly on
        or off, and the parity agrees: a straddling or misread frame is invalid (-1), never
        a wrong code. About 100x faster than read_batch, for checking every frame's code.
        """
        imgs = np.asarray(images)
        if len(imgs) == 0:
            return np.empty(0, np.int64), np.empty(0, bool)
        y, sig = levels_batch(imgs, self.layout)
        y = y / self.gains
        sig = sig / self.gains
        black = y[:, TC.REF_OFF]
        full = y[:, TC.REF_ON] - black
        lit = full >= np.maximum(self.min_full_scale_dn, 8 * np.hypot(sig[:, TC.REF_ON], sig[:, TC.REF_OFF]))
        frac = (y - black[:, None]) / np.where(lit, full, 1.0)[:, None]
        bits = frac[:, _CODE]
        on, off = bits > 1 - self.tau, bits < self.tau
        clean = np.all(on | off, axis=1)
        gray = (on.astype(np.int64) << np.arange(TC.CODE_BITS)).sum(axis=1)
        # Gray -> binary: b = g ^ (g >> 1) ^ (g >> 2) ^ ...
        code = gray.copy()
        shift = 1
        while shift < TC.CODE_BITS:
            code ^= code >> shift
            shift <<= 1
        par = frac[:, TC.PARITY]
        par_clean = (par > 1 - self.tau) | (par < self.tau)
        # The parity of a Gray code is its value's lowest bit (TC.parity_bit(seq) == seq & 1).
        valid = lit & clean & par_clean & ((par > 0.5).astype(np.int64) == (code & 1))
        return np.where(valid, code, -1), valid

    def read(self, image: np.ndarray) -> TimecodeReading:
        """(H, W) image of the panel -> TimecodeReading."""
        return self.read_levels(measure(image, self.layout))

    def read_levels(self, lv: LedLevels) -> TimecodeReading:
        """LED levels (sync.panel.measure) -> TimecodeReading."""
        y = np.asarray(lv.levels, dtype=float) / self.gains
        sig = np.maximum(np.asarray(lv.sigma, dtype=float) / self.gains, 1e-6)
        black = y[TC.REF_OFF]
        full = y[TC.REF_ON] - black
        full_sigma = math.hypot(sig[TC.REF_ON], sig[TC.REF_OFF])
        if not full >= max(self.min_full_scale_dn, 8 * full_sigma):
            return TimecodeReading(-1, False, math.nan, math.nan, full_scale_dn=float(full),
                                   reason=f"panel dark: reference LED {full:.1f} DN above black "
                                          f"(need {max(self.min_full_scale_dn, 8 * full_sigma):.1f})")
        frac = (y - black) / full
        seq, straddle, code_reason = self._read_code(frac)
        fit = self._fit_phase(y, sig, frac, seq if seq >= 0 else None, straddle)
        valid = seq >= 0 and not straddle and not code_reason
        reason = code_reason
        if fit is not None and valid:
            # Safety net: the phase fit must agree that the exposure sat in one code's period.
            outside = (max(0.0, -fit.start_ns) + max(0.0, fit.end_ns - self.period_ns)) / max(fit.end_ns - fit.start_ns, 1.0)
            if outside > self.tau + 0.1:
                valid, reason = False, f"code and phase disagree: {outside:.0%} of the exposure outside its period"
        if fit is None:
            start = end = s_sig = e_sig = chi2 = math.nan
            reason = reason or "phase fit failed"
        else:
            start, end = (fit.start_ns + self.zero_offset_ns) / 1e3, (fit.end_ns + self.zero_offset_ns) / 1e3
            s_sig, e_sig, chi2 = fit.start_sigma_ns / 1e3, fit.end_sigma_ns / 1e3, fit.chi2
            if fit.note and not reason:
                reason = fit.note
        return TimecodeReading(int(seq), bool(valid), start, end, s_sig, e_sig, bool(straddle), float(full),
                               float(chi2), reason)

    # ------------------------------------------------------------ code LEDs

    def _read_code(self, frac: np.ndarray) -> tuple[int, bool, str]:
        """Code LED fractions of full scale -> (seq or -1, straddle, reason if not valid)."""
        tau = self.tau
        bits = frac[_CODE]
        on, off = bits > 1 - tau, bits < tau
        amb = np.flatnonzero(~(on | off))
        par = frac[TC.PARITY]
        par_amb = tau <= par <= 1 - tau
        value = int(np.sum((1 << np.arange(TC.CODE_BITS))[on]))
        if len(amb) == 0:
            seq = TC.gray_decode(value)
            if par_amb:
                return -1, False, f"parity LED part-lit ({par:.2f} of full scale) with a clean code"
            if int(par > 0.5) != TC.parity_bit(seq):
                return -1, False, f"parity mismatch for code {value:#04x}: a code LED misread or dead"
            return seq, False, ""
        if len(amb) > 1:
            return -1, False, f"{len(amb)} code LEDs part-lit ({', '.join(f'{bits[i]:.2f}' for i in amb)})"
        bit = int(amb[0])
        s0, s1 = TC.gray_decode(value), TC.gray_decode(value | (1 << bit))
        if (s1 - s0) % TC.CODE_MOD == 1:
            earlier, after = s0, bits[bit]  # the bit rose at the edge: its light is the part after
        elif (s0 - s1) % TC.CODE_MOD == 1:
            earlier, after = s1, 1 - bits[bit]
        else:  # cannot happen for a Gray code step; a misread LED
            return -1, False, f"code LED {bit} part-lit between non-consecutive codes"
        par_after = par if TC.parity_bit(earlier) == 0 else 1 - par
        if abs(par_after - after) > max(0.2, 5 * 0.02):
            return -1, False, f"straddle fractions disagree: code LED {after:.2f}, parity {par_after:.2f}"
        return earlier, True, f"exposure straddles strobe edges {earlier} -> {(earlier + 1) % TC.CODE_MOD} ({after:.0%} after)"

    # ------------------------------------------------------------ phase LEDs

    def _patterns(self, seq: int | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(pattern (S, L), cumulative lit time (S+1, L), LED indices) on the fit's timeline."""
        if seq is None:
            return self._base_pat, self._base_cum, self._base_leds
        per = np.array([TC.code_bits(seq + p) | TC.parity_bit(seq + p) << TC.CODE_BITS for p in _PERIODS])
        bits = ((per[self._period_code][:, None] >> np.arange(TC.CODE_BITS + 1)[None, :]) & 1).astype(float)
        pat = np.hstack([self._base_pat, bits])
        cum = np.hstack([self._base_cum, _cumulate(bits, self.steplen)])
        return pat, cum, self._all_leds

    def _initial_guesses(self, frac: np.ndarray, keep: int = 4, apart: int = 3) -> list[tuple[float, float]]:
        """Gain-free (midpoint, length) guesses in ns, best first: the phase LEDs' light as
        fractions of full scale against every window of whole steps in a period, keeping the
        best ``keep`` that are more than ``apart`` steps from each other at either end."""
        q = frac[_PHASE]
        # Row by row rather than through BLAS, whose threads cost more than this small product.
        dot = self._grid_model[0] * np.float32(q[0])
        for j in range(1, TC.PHASE_BITS):
            dot += self._grid_model[j] * np.float32(q[j])
        sse = (self._grid_norm2 - 2 * dot).reshape(TC.PHASE_STEPS, TC.PHASE_STEPS)
        out = []
        G = TC.PHASE_STEPS
        for _ in range(keep):
            k = int(np.argmin(sse))
            if not np.isfinite(sse.flat[k]):
                break
            a, b = self._grid_windows[k]
            out.append(((a + b) / 2 % self.period_ns, b - a))
            i, n = divmod(k, G)  # start step, length - 1 (in steps)
            for di in range(-apart, apart + 1):  # same start and end within `apart` steps
                ii = (i + di) % G
                lo, hi = max(n - di - apart, 0), min(n - di + apart + 1, G)
                if lo < hi:
                    sse[ii, lo:hi] = np.inf
        return out

    def _phase_only(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(K,) windows -> (K, 8) lit time of each phase LED, ns."""
        return _lit(self.t0, self.phase_pat, self.phase_cum, b) - _lit(self.t0, self.phase_pat, self.phase_cum, a)

    def _fit_phase(self, y: np.ndarray, sig: np.ndarray, frac: np.ndarray, seq: int | None,
                   straddle: bool) -> _Fit | None:
        pat, cum, leds = self._patterns(seq)
        yy, ww = y[leds], 1.0 / sig[leds]
        good = 1 + 6 / math.sqrt(len(leds))  # a chi2 the right window reaches (noise only)
        best = None
        for mid, length in self._initial_guesses(frac):
            mid = self._representative(mid, straddle)
            fit = self._local_fit(yy, ww, pat, cum, mid - length / 2, mid + length / 2)
            if fit is not None and (best is None or fit.chi2 < best.chi2):
                best = fit
            if best is not None and best.chi2 <= good:
                break
        if best is None:
            return None
        if not best.chi2 <= self.max_chi2:
            log.debug("timecode phase fit chi2 %.1f > %.1f", best.chi2, self.max_chi2)
            return _Fit(math.nan, math.nan, math.nan, math.nan, best.chi2,
                        f"phase fit poor (chi2 {best.chi2:.1f}): blur, saturation or a wrong period?")
        return best

    def _representative(self, mid: float, straddle: bool) -> float:
        """Place a midpoint known mod T: inside period 0, or at the edge after it when straddling."""
        T = float(self.period_ns)
        if straddle:
            return min((mid + k * T for k in (-1, 0, 1)), key=lambda m: abs(m - T))
        return mid % T

    def _local_fit(self, y, w, pat, cum, a0: float, b0: float, half: int = 4, per_step: int = 4,
                   max_moves: int = 4) -> _Fit | None:
        """Best window near (a0, b0): a grid in (a, b) of step/per_step over ±half steps, moved
        while its optimum sits on the grid's edge, then the exact LS in the cells around it."""
        s = self.step_ns
        offs = s * np.arange(-half * per_step, half * per_step + 1) / per_step
        lo, hi = self.t0[0], self.t0[-1]
        for _ in range(max_moves):
            A, B = np.meshgrid(np.clip(a0 + offs, lo, hi), np.clip(b0 + offs, lo, hi), indexing="ij")
            A, B = A.ravel(), B.ravel()
            keep = B - A > s / per_step
            if not np.any(keep):
                return None
            A, B = A[keep], B[keep]
            sse = _profiled_sse(_lit(self.t0, pat, cum, B) - _lit(self.t0, pat, cum, A), y, w)
            k = int(np.argmin(sse))
            moved = abs(A[k] - a0) >= offs[-1] - 1e-9 or abs(B[k] - b0) >= offs[-1] - 1e-9
            a0, b0 = float(A[k]), float(B[k])
            if not moved:
                break
        return self._polish(y, w, pat, cum, a0, b0, float(sse[k]))

    def _polish(self, y, w, pat, cum, a0: float, b0: float, grid_sse: float) -> _Fit:
        """Exact weighted LS in the step cells next to (a0, b0); the best feasible one."""
        nsteps = len(self.steplen)
        ia = int(np.clip(np.searchsorted(self.t0, a0, side="right") - 1, 0, nsteps - 1))
        ib = int(np.clip(np.searchsorted(self.t0, b0, side="right") - 1, 0, nsteps - 1))
        na, nb = np.meshgrid(np.arange(ia - 1, ia + 2), np.arange(ib - 1, ib + 2), indexing="ij")
        na, nb = na.ravel(), nb.ravel()
        ok = (na >= 0) & (nb < nsteps) & (nb >= na)
        na, nb = na[ok], nb[ok]
        L = len(y)
        best_score, best = math.inf, None
        for solver, sel in ((self._solve_full, nb >= na + 2), (self._solve_short, nb < na + 2)):
            if not np.any(sel):
                continue
            f = solver(y, w, pat, cum, na[sel], nb[sel])
            # Plain SSE: every cell and pinned variant is the same model over a part of the
            # (a, b) plane, so the smallest feasible SSE is the constrained optimum.
            score = np.where(f["feasible"], f["sse"], math.inf)
            i = int(np.argmin(score))
            if score[i] < best_score:
                best_score, best = score[i], (f, i)
        if best is None:  # no cell solution inside its cell: keep the grid's window
            return _Fit(a0, b0, math.nan, math.nan, grid_sse / max(L - 4, 1))
        f, i = best
        return f["finish"](i, float(f["sse"][i] / max(L - f["k"], 1)))

    def _solve_full(self, y, w, pat, cum, na, nb):
        """Hypotheses with a whole step inside: unknowns (δ, x, y, g·step), and the same with
        an end pinned to its cell's boundary (x = 0: a at the end of step n_a; y = 0: b at
        the start of step n_b), where the optimum sits on a kink between two cells."""
        s = self.step_ns
        H, L = len(na), len(y)
        A = np.empty((H, L, 4))
        A[:, :, 0] = 1.0
        A[:, :, 1] = pat[na]
        A[:, :, 2] = pat[nb]
        A[:, :, 3] = (cum[nb] - cum[na + 1]) / s
        Aw = A * w[None, :, None]
        yw = y * w
        M = np.einsum("hli,hlj->hij", Aw, Aw)
        v = np.einsum("hli,l->hi", Aw, yw)
        ok = np.abs(np.linalg.det(M)) > 1e-9
        M[~ok] += np.eye(4) * 1e-6  # degenerate hypotheses: keep the batch solvable, rejected below
        cov = np.linalg.inv(M)  # of the free solve: the sigmas of every variant of the cell
        thetas, sses, feas = [], [], []
        for free in ((0, 1, 2, 3), (0, 2, 3), (0, 1, 3), (0, 3)):
            idx = np.array(free)
            # Steps the window touches once an end is pinned to a boundary; with only two,
            # "whole middle step" and "partial step" light look alike: g is not in the data
            # and the short-exposure solve (one cell over) must answer instead.
            touched = nb - na + 1 - (1 not in free) - (2 not in free)
            Mv = M[:, idx[:, None], idx[None, :]]
            th = np.zeros((H, 4))
            th[:, idx] = np.linalg.solve(Mv, v[:, idx, None])[..., 0]
            resid = yw[None, :] - np.einsum("hli,hi->hl", Aw, th)
            gs = th[:, 3]
            with np.errstate(invalid="ignore"):
                xmax = gs * self.steplen[na] / s
                ymax = gs * self.steplen[nb] / s
                # The cells tile the (a, b) plane: the optimum is inside its own cell or on
                # its edge, so no tolerance (a neighbour's SSE would be misattributed).
                tol = 1e-9 * np.abs(gs)
                f = (ok & (gs > 0) & (touched >= 3) & (th[:, 1] >= -tol) & (th[:, 1] <= xmax + tol)
                     & (th[:, 2] >= -tol) & (th[:, 2] <= ymax + tol))
            thetas.append(th)
            sses.append(np.sum(resid * resid, axis=1))
            feas.append(f)
        theta, sse, feasible = np.concatenate(thetas), np.concatenate(sses), np.concatenate(feas)
        cell = np.tile(np.arange(H), 4)

        def finish(i, chi2):
            c = cell[i]
            _, xi, yi, gsi = theta[i]
            g = gsi / s  # DN per ns
            xi = float(np.clip(xi, 0, gsi * self.steplen[na[c]] / s))
            yi = float(np.clip(yi, 0, gsi * self.steplen[nb[c]] / s))
            # Steps with light beyond noise: with two or fewer, a shorter window across the
            # same boundary explains the data as well, so the length (g) is not known.
            lit = [(int(na[c]), xi)] if xi > 3 * math.sqrt(cov[c, 1, 1]) else []
            lit += [(n, gsi * self.steplen[n] / s) for n in range(na[c] + 1, nb[c])]
            lit += [(int(nb[c]), yi)] if yi > 3 * math.sqrt(cov[c, 2, 2]) else []
            if len(lit) <= 2:
                return self._hinted(lit, chi2)
            a = self.t0[na[c] + 1] - xi / g
            b = self.t0[nb[c]] + yi / g
            ja = np.array([0, -1 / g, 0, xi / (g * gsi)])  # ∂a/∂θ, θ = (δ, x, y, g·s)
            jb = np.array([0, 0, 1 / g, -yi / (g * gsi)])
            return _Fit(float(a), float(b), math.sqrt(max(float(ja @ cov[c] @ ja), 0.0)),
                        math.sqrt(max(float(jb @ cov[c] @ jb), 0.0)), chi2)

        return {"sse": sse, "feasible": feasible, "k": 4, "finish": finish}

    def _hinted(self, lit: list[tuple[int, float]], chi2: float) -> _Fit:
        """A window whose light falls in one or two steps: its length is not in the data.
        lit: (step, light) of those steps. With exposure_hint_us, place a window of that
        length: across the boundary in proportion to the two lights, or centred on the one."""
        note = "exposure too short for the panel to read its length"
        hint = self.exposure_hint_ns
        if hint is None or not lit:
            return _Fit(math.nan, math.nan, math.nan, math.nan, chi2, note + ": pass exposure_hint_us")
        if len(lit) == 1 or lit[0][1] + lit[1][1] <= 0:
            n = lit[0][0]
            mid = self.t0[n] + self.steplen[n] / 2
            sd = self.steplen[n] / math.sqrt(12)
            return _Fit(mid - hint / 2, mid + hint / 2, sd, sd, chi2, note + ": midpoint of its step only")
        (_, l1), (n2, l2) = lit
        a = self.t0[n2] - hint * l1 / (l1 + l2)
        return _Fit(a, a + hint, math.nan, math.nan, chi2, note + ": times from exposure_hint_us")

    def _solve_short(self, y, w, pat, cum, na, nb):
        """Exposures within one or two steps: the light scale g is not in the data."""
        H, L = len(na), len(y)
        A = np.zeros((H, L, 3))
        A[:, :, 0] = 1.0
        A[:, :, 1] = pat[na]
        A[:, :, 2] = np.where((nb > na)[:, None], pat[nb], 0.0)
        one = nb == na
        A[one, :, 2] = 0.0
        Aw = A * w[None, :, None]
        yw = y * w
        M = np.einsum("hli,hlj->hij", Aw, Aw)
        M[one, 2, 2] = 1.0  # single-step hypotheses have one light unknown
        v = np.einsum("hli,l->hi", Aw, yw)
        theta = np.linalg.solve(M, v[..., None])[..., 0]
        resid = yw[None, :] - np.einsum("hli,hi->hl", Aw, theta)
        sse = np.sum(resid * resid, axis=1)
        feasible = (theta[:, 1] > 0) & ((theta[:, 2] > 0) | one)

        def finish(i, chi2):
            if one[i]:
                return self._hinted([(int(na[i]), max(theta[i, 1], 0.0))], chi2)
            return self._hinted([(int(na[i]), max(theta[i, 1], 0.0)), (int(nb[i]), max(theta[i, 2], 0.0))], chi2)

        return {"sse": sse, "feasible": feasible, "k": 3, "finish": finish}


def _profiled_sse(on: np.ndarray, y: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(K, L) lit times of K windows -> (K,) weighted SSE of y ≈ δ + g·on with δ, g fitted
    (inf where g <= 0)."""
    w2 = w * w
    sw, sy, syy = w2.sum(), w2 @ y, w2 @ (y * y)
    so, soo, soy = on @ w2, (on * on) @ w2, on @ (w2 * y)
    det = sw * soo - so * so
    with np.errstate(divide="ignore", invalid="ignore"):
        g = (sw * soy - so * sy) / det
        d = (sy - g * so) / sw
        sse = syy - d * sy - g * soy
    return np.where((g > 0) & (det > 0), sse, np.inf)


def _cumulate(pat: np.ndarray, steplen: np.ndarray) -> np.ndarray:
    """(S, L) patterns -> (S+1, L) lit time from the timeline's start to each step start."""
    out = np.zeros((pat.shape[0] + 1, pat.shape[1]))
    np.cumsum(pat * steplen[:, None], axis=0, out=out[1:])
    return out


def _lit(t0: np.ndarray, pat: np.ndarray, cum: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(K,) times -> (K, L) lit time from the timeline's start to t."""
    t = np.asarray(t, dtype=float)
    n = np.clip(np.searchsorted(t0, t, side="right") - 1, 0, pat.shape[0] - 1)
    return cum[n] + pat[n] * (t - t0[n])[:, None]


def decode(image: np.ndarray, period_ns: int, layout: PixelLayout = PixelLayout(), **options) -> TimecodeReading:
    """One-off decode (builds the tables each call; keep a TimecodeDecoder for a stream)."""
    return TimecodeDecoder(period_ns, layout, **options).read(image)


# ---------------------------------------------------------------- sequence helpers


def unwrap_codes(codes, expected, bits: int = TC.CODE_BITS) -> np.ndarray:
    """Codes mod 2**bits -> full sequence numbers nearest the expected ones.

    codes: (F,) decoded codes, -1 where none. expected: (F,) the sequence number each frame
    should show (e.g. from the camera frame counter or host time), within 2**(bits-1).
    Returns (F,) int64, -1 where codes are -1.
    """
    c = np.asarray(codes, dtype=np.int64)
    e = np.asarray(expected, dtype=np.int64)
    if c.shape != e.shape:
        raise SyncError(f"unwrap_codes: {c.shape[0] if c.ndim else 1} codes but "
                        f"{e.shape[0] if e.ndim else 1} expected sequence numbers; pass one each")
    mod = 1 << bits
    if np.any((c < -1) | (c >= mod)):
        raise SyncError(f"unwrap_codes: codes must be -1 or in 0..{mod - 1}")
    full = e + ((c - e + mod // 2) % mod) - mod // 2
    return np.where(c < 0, -1, full)


def code_offsets(codes, valid, expected, bits: int = TC.CODE_BITS) -> np.ndarray:
    """(F,) shown minus expected sequence number per frame: 0 in step, ±k a k-frame slip,
    NaN where the code is invalid. Slips beyond ±2**(bits-1) alias."""
    v = np.asarray(valid, dtype=bool)
    c = np.where(v, np.asarray(codes, dtype=np.int64), -1)
    full = unwrap_codes(c, expected, bits)
    return np.where(v & (c >= 0), (full - np.asarray(expected, dtype=np.int64)).astype(float), np.nan)


def unwrap_sequence(codes, valid, bits: int = TC.CODE_BITS) -> np.ndarray:
    """(F,) codes in frame order -> unwrapped sequence numbers (float64, NaN where invalid),
    starting from the first valid code and assuming fewer than 2**(bits-1) strobes between
    consecutive valid frames."""
    v = np.asarray(valid, dtype=bool) & (np.asarray(codes) >= 0)
    c = np.asarray(codes, dtype=np.int64)
    out = np.full(c.shape, np.nan)
    idx = np.flatnonzero(v)
    if idx.size == 0:
        return out
    out[idx] = unwrap(c[idx], bits)
    return out
