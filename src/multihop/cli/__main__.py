"""``python -m multihop.cli``: the same as the ``multihop`` command."""

from .entry import main

raise SystemExit(main())
