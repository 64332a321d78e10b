"""Checks of an edited agent: the counted env check, statistics, and audits."""
