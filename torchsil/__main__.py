"""``python -m torchsil <command> ...``: see :mod:`torchsil.cli`."""
import sys

from torchsil.cli import main

if __name__ == "__main__":
    sys.exit(main())
