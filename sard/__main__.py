"""`python -m sard` is the same as the `sard` console script."""

from sard.cli.main import main

raise SystemExit(main())
