"""Helpers shared by the tests: the tiny model (`tiny`) and tiny `dcling train` runs (`train_runs`)."""
