"""Benchmarks: each script is run from the repository root as a module (``python -m bench.NAME``),
prints a table and, as its last line, one JSON object with its issue's figures."""
