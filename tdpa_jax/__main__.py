import sys

from .cli import main

if __name__ == "__main__":  # not when a spawned figure worker re-imports this module (io.figure_workers)
    sys.exit(main())
