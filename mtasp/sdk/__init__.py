"""Glue around the Cogment Python SDK: the shared context set-up and weights through the model registry."""
