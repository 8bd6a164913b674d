"""Stage 2 and after: training a structure, comparing structures, playing and exporting a run."""
