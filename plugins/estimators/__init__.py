"""Instance-hypothesis estimators. ``sampling`` holds the batched minimal-sample generation and
scoring they share; ``sequential_ransac`` is the learning-free default, the others are the
paper's comparison methods (T-linkage, RansaCov, ECC, PointCLM with its learned embedding and its
learning-free variant ``spectral_compat``, CONSAC's learned sampler, PPF voting, direct)."""
