"""Errors of the board layer. Each message says what went wrong and what to do."""

from __future__ import annotations

from firmware_proto.errors import MocapRigError


class BoardError(MocapRigError):
    """Anything that went wrong talking to a trigger board."""


class BoardTimeout(BoardError):
    """The board did not answer in time."""


class BoardDisconnected(BoardError):
    """The link to the board is gone (unplugged, port closed, device reset)."""


class BoardProtocolError(BoardError):
    """The board answered with something the protocol does not allow."""


class BoardVersionError(BoardProtocolError):
    """The board speaks another major protocol version."""


class BoardNack(BoardError):
    """The board refused a request; ``code`` and ``reason`` are the board's own."""

    def __init__(self, request: str, code: int, code_name: str, reason: str):
        super().__init__(f"board refused {request}: {code_name}: {reason}")
        self.request = request
        self.code = code
        self.code_name = code_name
        self.reason = reason


class BoardBusy(BoardNack):
    """The board is still strobing from an earlier run, e.g. of a client killed before it could stop it."""

    def __init__(self, nack: BoardNack, url: str):
        BoardNack.__init__(self, nack.request, nack.code, nack.code_name, nack.reason)
        self.args = (f"{url} is still strobing from an earlier run (its client went away without stopping it); "
                     f"stop it with `mocap-rig board stop --board {url}`, or pass --stop-first",)


class StrobeOverflow(BoardError):
    """The host's strobe buffer filled up because strobes were not read fast enough."""

    def __init__(self, dropped: int, capacity: int):
        super().__init__(
            f"{dropped} strobe events dropped: the buffer of {capacity} was full; "
            "read strobes faster or open the board with a larger event_buffer"
        )
        self.dropped = dropped
        self.capacity = capacity


class BadURL(BoardError, ValueError):
    """A board URL this SDK cannot open."""


class BoardConfigError(BoardError, ValueError):
    """A strobe configuration the board cannot run (rate, count, channels)."""
