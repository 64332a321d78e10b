"""The trajectory store and the content-named cache of agents, stores and baselines."""
