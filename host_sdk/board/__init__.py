"""Trigger board client: open by URL, configure, start, stop, read strobes, ping."""

from .client import BoardInfo, BoardStatus, LinkStats, Pong, TriggerBoard
from .discovery import FoundBoard, find_boards
from .errors import (BadURL, BoardConfigError, BoardDisconnected, BoardError, BoardNack, BoardProtocolError,
                     BoardTimeout, BoardVersionError, StrobeOverflow)
from .transports import Transport, open_transport, register_scheme

__all__ = [
    "BadURL", "BoardConfigError", "BoardDisconnected", "BoardError", "BoardInfo", "BoardNack",
    "BoardProtocolError", "BoardStatus", "BoardTimeout", "BoardVersionError", "FoundBoard", "LinkStats", "Pong",
    "StrobeOverflow", "Transport", "TriggerBoard", "find_boards", "open_transport", "register_scheme",
]
