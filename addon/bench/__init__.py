"""Benchmarks (synth, infer, live, bake), each returning one JSON shape: figures measured side by side."""
