"""Agents: the actor-critic, saving and loading it, PPO training, and the one way of running episodes."""
