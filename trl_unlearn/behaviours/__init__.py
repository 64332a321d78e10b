"""The behaviour language (regions are behaviours of the observation), its monitor and TorchRL transforms."""
