"""Benchmarks: ``python -m bench --json FILE [--quick]`` (see ``bench/__main__.py``)."""
