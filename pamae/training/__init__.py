"""`pamae train`'s machinery above the models: the objectives, the context cache, the run setup,
the loop, its logs and its run directory (pamae/training/train.py is the command)."""
