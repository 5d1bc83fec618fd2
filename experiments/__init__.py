"""TopoCap experiments at CPU scale (budgets of minutes): the scripts behind the results tables of docs/topocap.md,
their configs (``experiments/configs/``), generated data and placeholder videos for the tests, and the
true-joints diagnostic's registration. Not installed: run them from the repository root, ``python -m
experiments.NAME``. The history of their runs is benchmarks/results/topocap-log.md."""
