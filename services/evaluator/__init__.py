"""Evaluator service: follows the weights and reports SPL and success per split."""
