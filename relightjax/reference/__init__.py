"""Reference renders for tests, experiments and benchmarks (optional extra; nothing in the core imports it)."""
