"""Test-only code that the training command imports by name (``+callbacks.x._target_=tests.helpers...``).

A subprocess finds it with the repository root on ``PYTHONPATH``; nothing here ships.
"""
