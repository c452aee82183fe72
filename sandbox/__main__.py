"""`python -m sandbox ...` is the same as the `recon` command."""

from sandbox.cli import main

raise SystemExit(main())
