"""The experiment harness of issue 5 (experiments/run.py)."""
