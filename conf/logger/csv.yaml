# TorchRL CSVLogger: <run dir>/logs/<name>/scalars/*.csv
backend: csv
