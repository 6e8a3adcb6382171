"""Models: the policies (Random, Baseline, Ours and its variants) and frozen visual features."""
