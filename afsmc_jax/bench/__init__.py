"""The benchmark (afsmc bench)."""
