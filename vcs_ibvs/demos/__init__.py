"""What ``make demo`` and ``make paper`` run (python -m), and the report of a recorded run."""
