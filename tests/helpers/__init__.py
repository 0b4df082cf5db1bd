"""Helpers shared by the tests: the tiny model (`tiny`), tiny `dcling train` runs (`train_runs`), the compile
setting of plumbing tests (`compile_mode`) and the experiments/ scripts as modules (`experiments`)."""
