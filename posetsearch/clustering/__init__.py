"""Clustering: per-run uncertainty series to ordered levels (DTW k-means, the elbow, the
separation rule), with nothing of the runs that made the series."""
