"""Experiments: a grid of configs x seeds, run resumably; cell results, cross-seed statistics, reports."""
