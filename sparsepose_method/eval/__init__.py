"""Evaluation: pose and depth metrics against ground truth, training progress, reports and benchmark glue.

Sim(3) alignment and image metrics, which data/ and model/ use too, live at the package's top level
(:mod:`sparsepose_method.geometry`, :mod:`sparsepose_method.image_metrics`).
"""
