"""Reusable test helpers (service subprocesses, free ports, bounded waits)."""
