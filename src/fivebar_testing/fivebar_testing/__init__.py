"""Test harness of the fivebar workspace (tests and benches only)."""
