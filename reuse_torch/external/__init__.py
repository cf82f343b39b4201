"""Bridges to outside renderers, used as independent references in benchmarks and slow tests."""
