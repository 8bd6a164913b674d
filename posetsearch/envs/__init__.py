"""Environments: creation from a spec, module naming, discretisation, built-in toy envs."""

from .discretise import DiscretiseActions, bin_values
from .make import ModuleInfo, make_env, resolve_modules

__all__ = ["DiscretiseActions", "ModuleInfo", "bin_values", "make_env", "resolve_modules"]
