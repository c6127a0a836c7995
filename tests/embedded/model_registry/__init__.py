"""Model registry tests (a package, so that they can import tests.helpers)."""
