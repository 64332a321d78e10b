"""Imported first by the package: in the CLI's process, a Ctrl-C during the imports is one line and 130.

``python -m trl_unlearn`` imports the package, torch and Hydra for seconds before
``__main__.cli`` can install its handler; Python's own would print a traceback meanwhile.
"""

from trl_unlearn.common.errors import install_early_interrupt_handler

install_early_interrupt_handler()
