"""MT-ASP: Multi-Teacher Asymmetric Self-Play, as a distributed training service on Cogment."""

__version__ = "0.1.0"
