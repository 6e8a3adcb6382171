"""Benchmarks behind `ctxnav bench world` and `ctxnav bench learning`: each prints a table and writes JSON;
figures go to docs/benchmarks.md. (`ctxnav bench throughput` starts services, so it lives with them:
services/throughput.py.)"""
