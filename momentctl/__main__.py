"""``python -m momentctl``: the same command as ``momentctl`` (useful without the console script)."""

import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
