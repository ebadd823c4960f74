import sys

from .cli import main

if __name__ == "__main__":  # not again in spawned sweep workers
    sys.exit(main())
