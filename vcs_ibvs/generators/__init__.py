"""Generators of the shipped data: the bags under bags/ (python -m)."""
