"""``python -m pbrcli`` is ``pbrmap``."""

from pbrcli.cli import main

main()
