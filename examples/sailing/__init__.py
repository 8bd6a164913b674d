"""The sailing game now ships in the package (``posetsearch.envs.sailing``); this name stays
for scripts written against the checkout's ``examples.sailing:SailingEnv``."""

from posetsearch.envs.sailing import SailingEnv

__all__ = ["SailingEnv"]
