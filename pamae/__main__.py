"""`python -m pamae ...` is the `pamae` command; torchrun starts it as `torchrun ... -m pamae train ...`."""

import sys

from pamae.cli import main

sys.exit(main())
