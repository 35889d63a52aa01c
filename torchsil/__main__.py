"""``python -m torchsil track ...``: see :mod:`torchsil.cli`."""
import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
