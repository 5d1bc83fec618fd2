"""Parts of the training loop that every registered model shares: optimiser and schedule, run logs, DDP.

The loop itself is :func:`topocap_model.train.train`; resume and EMA live in :mod:`topocap_model.checkpoint`.
"""
