"""A run's outputs: the column sink and the files (``files``), ``summary.json``
(``summary``), a run over zenoh's outputs from its recording (``recorded``), exports and
plots."""
