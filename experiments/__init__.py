"""The experiments built on the library: the benchmark, the paper figures, the grid studies.

Not installed with the packages: run from the repository's root, by the Makefile's targets.
"""
