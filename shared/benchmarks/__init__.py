"""Benchmarks behind `ctxnav bench`: each prints a table and writes JSON; figures go to docs/benchmarks.md."""
