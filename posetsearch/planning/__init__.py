"""Planning: a spec resolved into everything a run will do, before any training starts."""
