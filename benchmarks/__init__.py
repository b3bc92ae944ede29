"""Benchmarks and GPU tooling: commands that time, profile or size the library and print a table
(``python -m benchmarks.<name>``), and the GPU shell scripts that run them in one call."""
