"""Slice autoencoders, registered by name (``model.preset`` in the config)."""

from cvr.models import jain2017, shuffle  # noqa: F401  (register the presets)
from cvr.models.base import SliceAutoencoder
from cvr.models.registry import MODELS, build_model, register_model

__all__ = ["MODELS", "SliceAutoencoder", "build_model", "register_model"]
