"""What the trigger board can do, checked on the host before any work: the one place per value.

The limits are the firmware's (``firmware_proto.core``) and the wire's (CONFIGURE carries period,
pulse and count as unsigned 32-bit fields), so a request the board would refuse, or that would not
fit in its message, is told in the caller's own words instead of as a board NACK or an OverflowError.
"""

from __future__ import annotations

import math

from firmware_proto import core as fw_core

from .errors import BoardConfigError

__all__ = ["MIN_RATE_HZ", "MAX_RATE_HZ", "MAX_COUNT", "check_strobe_timing"]

_U32 = 0xFFFFFFFF
MIN_RATE_HZ = 1e9 / _U32  # the longest period a u32 of ns holds, 4.29 s
MAX_RATE_HZ = 1e9 / fw_core.MIN_PERIOD_NS
MAX_COUNT = _U32
MIN_PULSE_S = fw_core.MIN_PULSE_NS * 1e-9


def check_strobe_timing(rate_hz: float, count: int | None = None, pulse_s: float | None = None, *,
                        rate_name: str = "rate_hz", count_name: str = "count", pulse_name: str = "pulse_s",
                        pulse_scale: float = 1.0) -> None:
    """Raise BoardConfigError, naming the value as the caller knows it (rate_name, ...), if the board cannot
    strobe at rate_hz, count times (None: until stopped), with pulses of pulse_s (None: the default).

    pulse_scale: the unit pulse_name is in, per second (1e6 for an option in µs), for the message.
    """
    if not (math.isfinite(rate_hz) and MIN_RATE_HZ <= rate_hz <= MAX_RATE_HZ):
        side = "below the board's" if not rate_hz > MIN_RATE_HZ else "above the board's"
        limit = f"{MIN_RATE_HZ:.3g} Hz minimum (4.29 s period)" if side.startswith("below") \
            else f"{MAX_RATE_HZ:g} Hz maximum"
        if not math.isfinite(rate_hz):
            side, limit = "not a finite rate; give one within", f"{MIN_RATE_HZ:.3g}..{MAX_RATE_HZ:g} Hz"
        raise BoardConfigError(f"{rate_name} {rate_hz:g}: {side} {limit}")
    if count is not None and not 1 <= count <= MAX_COUNT:
        raise BoardConfigError(f"{count_name} {count}: the board runs 1 to {MAX_COUNT} strobes per run "
                               "(or until stopped)")
    if pulse_s is not None:
        period = 1.0 / rate_hz
        unit = {1.0: "s", 1e3: "ms", 1e6: "µs"}.get(pulse_scale, f"x{1 / pulse_scale:g} s")
        if not (math.isfinite(pulse_s) and MIN_PULSE_S <= pulse_s < period):
            raise BoardConfigError(f"{pulse_name} {pulse_s * pulse_scale:g}: a pulse must be at least "
                                   f"{MIN_PULSE_S * pulse_scale:g} {unit} and shorter than the period, "
                                   f"{period * pulse_scale:g} {unit} at {rate_hz:g} Hz")
