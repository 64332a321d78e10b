"""``python -m trl_unlearn.report <run or sweep dir>``: see :mod:`trl_unlearn.report.tables`."""


from trl_unlearn.common.errors import end_process
from trl_unlearn.report.tables import main

end_process(main())
