"""The baselines of Fig. 7 (Sec. V-C): other learners' algorithmic cores, one file each."""
