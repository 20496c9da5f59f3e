"""Camera backends chosen by URL (uvc://, oak://, and any plugin's: sim://, ...). Each loads on first open."""

from .base import Camera, CameraDisconnected, CameraError, CameraInfo, CameraTimeout, open_camera, register_scheme
from .buffered import BufferedCamera
from .discovery import FoundCamera, find_cameras

__all__ = ["BufferedCamera", "Camera", "CameraDisconnected", "CameraError", "CameraInfo", "CameraTimeout", "FoundCamera",
           "find_cameras", "open_camera", "register_scheme"]
