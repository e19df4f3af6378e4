"""``python -m ssr_cl`` is the ``ssr-cl`` command."""

import sys

from ssr_cl.cli import main

sys.exit(main())
