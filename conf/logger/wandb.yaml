# TorchRL WandbLogger in offline mode (needs `pip install wandb`; sync later with `wandb sync`)
backend: wandb
offline: true
