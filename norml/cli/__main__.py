"""`python -m norml.cli`, the same as `norml` and `python -m norml`."""

import sys

from norml.cli import main

if __name__ == "__main__":
    sys.exit(main())
