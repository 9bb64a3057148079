"""Benchmarks and measurement scripts, run as modules of the package from the repository root, e.g.
`.venv/bin/python -m bench.bench_robot`. Each module's docstring says what it measures; the figures of the
last runs are in docs/.
"""
