"""A sailing game whose three actions are not linked the way joints are (see env.py)."""

from .env import SailingEnv

__all__ = ["SailingEnv"]
