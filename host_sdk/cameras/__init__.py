"""Camera backends chosen by URL: sim://, uvc://, oak://."""

from .base import Camera, CameraDisconnected, CameraError, CameraInfo, CameraTimeout, open_camera, register_scheme

__all__ = ["Camera", "CameraDisconnected", "CameraError", "CameraInfo", "CameraTimeout", "open_camera",
           "register_scheme"]
