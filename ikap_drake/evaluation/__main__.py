"""``python -m ikap_drake.evaluation``: see :mod:`ikap_drake.evaluation._cli`."""

import sys

from ikap_drake.evaluation._cli import main

if __name__ == "__main__":
    sys.exit(main())
