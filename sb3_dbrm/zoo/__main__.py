"""``python -m sb3_dbrm.zoo COMMAND ...``: see :mod:`sb3_dbrm.zoo.cli`."""

import sys

from sb3_dbrm.zoo.cli import main

if __name__ == "__main__":
    sys.exit(main())
