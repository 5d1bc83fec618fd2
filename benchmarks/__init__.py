"""Benchmarks of the project (``make bench``); each module has a ``main()`` and runs with ``python -m``."""
