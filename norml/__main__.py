import sys

from norml.cli import main

sys.exit(main())
