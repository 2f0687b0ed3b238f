"""Experiments: paper reproduction, studies and benchmarks, runnable with python -m."""
