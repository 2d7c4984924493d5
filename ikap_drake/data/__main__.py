"""``python -m ikap_drake.data``: see :mod:`ikap_drake.data._cli`."""

import sys

from ikap_drake.data._cli import main

if __name__ == "__main__":
    sys.exit(main())
