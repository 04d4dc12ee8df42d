"""``python -m hmbench.cli``: the ``hmbench`` command."""

from hmbench.cli import main

main()
