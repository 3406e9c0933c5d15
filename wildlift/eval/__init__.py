"""Evaluation against ground truth, with trusted implementations of the metrics."""
