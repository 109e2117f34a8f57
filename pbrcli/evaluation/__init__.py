"""Evaluation against ground truth: the paper's Table I and error figures."""
