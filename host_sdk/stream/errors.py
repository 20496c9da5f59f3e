"""The live stream's exception."""

from host_sdk.errors import MocapRigError


class StreamError(MocapRigError, RuntimeError):
    """The stream cannot serve (an address that cannot be bound, a port in use) or a client spoke
    something other than the QTM RT protocol; the message says what was wrong and what to do."""
