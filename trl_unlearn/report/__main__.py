"""``python -m trl_unlearn.report <run or sweep dir>``: see :mod:`trl_unlearn.report.tables`."""

import sys

from trl_unlearn.report.tables import main

sys.exit(main())
