"""selfplay's environments: PettingZoo ``ParallelEnv`` games and their wrappers."""
