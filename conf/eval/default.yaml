# Evaluation before/after (both action modes) and the curve during unlearning.
# Fields, defaults and ranges: trl_unlearn.app.config.EvalConfig.
