"""``python -m cropheight_jax.cli COMMAND ...`` (same as ``cropheight``)."""
import sys

from cropheight_jax.cli import main

sys.exit(main())
