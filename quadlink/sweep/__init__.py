"""``quadlink sweep``: how robust is a formation? Monte Carlo and grid studies over payload,
wind, the paper's disturbances and any gain, flown by the in-process engine in batches."""
