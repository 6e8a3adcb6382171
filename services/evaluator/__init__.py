"""Evaluator service (issue 4): follows the weights and reports SPL and success per split."""
