"""MASSOL cooperation (Algorithm 1): messages, RF ranging models and ring weights."""

from massol.cooperation.messages import (BROADCAST_MODES, RawBroadcast, RawMessage, SetBroadcast, SetMessage,
                                         raw_message, set_message, spread_set_message)
from massol.cooperation.ranging import BoundedRanging, GaussianRanging, ranging_model
from massol.cooperation.rings import NOISE_MODELS, RING_METHODS, RingGeometry, dense_ring_weights, ring_weights

__all__ = ["BROADCAST_MODES", "NOISE_MODELS", "RING_METHODS", "BoundedRanging", "GaussianRanging", "RawBroadcast",
           "RawMessage", "RingGeometry", "SetBroadcast", "SetMessage", "dense_ring_weights", "ranging_model",
           "raw_message", "ring_weights", "set_message", "spread_set_message"]
