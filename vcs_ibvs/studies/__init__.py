"""Measurements and figures of docs/, each runnable with python -m, and ``make bench``."""
