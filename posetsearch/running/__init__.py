"""Running jobs: executors, worker processes, progress, run folders, checkpoints, provenance."""
