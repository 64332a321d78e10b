# The trajectory store: episodes of the base agent with sampled actions.
# Fields, defaults and ranges: trl_unlearn.app.config.DataConfig.
