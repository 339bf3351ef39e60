"""Command line, benchmarks and the benchmark matrix of dockbench."""
