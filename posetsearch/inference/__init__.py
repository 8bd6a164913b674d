"""Inference: stage-1 series clustered into levels, judged, and written as a structure file."""
