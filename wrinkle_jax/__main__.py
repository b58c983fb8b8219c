"""`python -m wrinkle_jax`: the `wrinkle-jax` command."""
import sys

from ._src.cli import main

if __name__ == "__main__":
    sys.exit(main())
