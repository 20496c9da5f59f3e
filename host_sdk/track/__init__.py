"""Tracking: 2D Kalman tracks per camera (the seed's model and occlusion rule).

    from host_sdk.track import Tracker2D, TrackParams, KalmanModel
"""

from .kalman2d import KalmanModel, TrackError, init_state, innovation_variance, predict, update
from .tracks2d import TrackFrame, TrackParams, Tracker2D

__all__ = ["KalmanModel", "TrackError", "init_state", "innovation_variance", "predict", "update", "TrackFrame",
           "TrackParams", "Tracker2D"]
