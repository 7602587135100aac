"""Benchmarks against peers in the same run: ``detector`` (``nestedtag bench``) and ``hard``
(``nestedtag bench --hard``)."""
