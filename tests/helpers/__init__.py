"""Helpers shared by the tests: the tiny model (`tiny`), tiny `dcling train` runs (`train_runs`) and the compile
setting of plumbing tests (`compile_mode`)."""
