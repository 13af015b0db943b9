"""``python -m pip_native ...`` is ``pip-native ...`` (also what ``torchrun -m pip_native train ...`` runs)."""

import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
