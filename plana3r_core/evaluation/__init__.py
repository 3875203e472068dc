"""Evaluation of a model against baselines on synthetic held-out and real pairs (`plana3r eval`)."""
