# No metrics logger (metrics.json and curve.csv are still written)
backend: null
