"""Hyperparameter search with Optuna, its trials dispatched like sweep jobs (`thaw search`)."""
