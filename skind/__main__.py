"""Entry point of the ``skind`` command."""

from __future__ import annotations

import sys

from skind.cli import main

if __name__ == "__main__":
    sys.exit(main())
