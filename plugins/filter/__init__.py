"""Instance filtering and optimisation: ``filter_optimize`` (paper Section 3.4) per model, and
``resolve_models``, which gathers several models' instances and resolves conflicts between them."""
