"""The app layer: the Hydra config schema, the pipeline a run goes through, the CLI around it."""
