"""Evaluation: pose metrics against ground truth, Sim(3) alignment, report glue."""
