"""`python -m vgiga_cli ...` is the `vgiga` program."""

import sys

from vgiga_cli.app import main

sys.exit(main())
