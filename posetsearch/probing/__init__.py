"""Stage 1: the parallel-structure runs with their uncertainty probes and stop rule."""
