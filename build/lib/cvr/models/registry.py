"""Model registry, after CompressAI's ``register_model``."""

from __future__ import annotations

from collections.abc import Callable

from cvr.errors import CvrError

MODELS: dict[str, Callable] = {}


def register_model(name: str) -> Callable:
    def decorator(cls):
        if name in MODELS:
            raise ValueError(f"model {name!r} is registered twice")
        MODELS[name] = cls
        cls.preset = name
        return cls

    return decorator


def build_model(preset: str, **kwargs):
    if preset not in MODELS:
        raise CvrError(f"unknown model preset {preset!r}; known presets: {', '.join(sorted(MODELS))}.")
    return MODELS[preset](**kwargs)
