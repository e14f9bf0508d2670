"""Fuzzing every parser of the project: the mutation engine, the targets and the runner.

``benchmarks/fuzz_all.py`` is the command line (docs/reliability.md, "Fuzzing"); the
``fuzz_*.py`` files beside this one are coverage-guided harnesses for atheris that reuse the
same targets and their checks.
"""
