"""Reports: tables and figures from run folders (``python -m trl_unlearn.report``), the run summary."""
