"""``python -m dspolicy``: the ``dspolicy`` command line (:func:`dspolicy.cli.main`)."""

import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
