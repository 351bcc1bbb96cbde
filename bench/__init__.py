"""Benchmarks: ``python -m bench --json FILE [--quick]`` (see ``bench/__main__.py``).

The provenance helpers (:func:`command_line`, :func:`machine`, :func:`describe_machine`) are
:mod:`soft_tube_gym.results`'s, which every recorded-result command shares.
"""

from soft_tube_gym.results import command_line, describe_machine, machine

__all__ = ["command_line", "describe_machine", "machine"]
