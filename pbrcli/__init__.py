"""pbrmap: target-oriented mapping of precariously balanced rocks from UAV flight logs.

The package is a library first (``pbrcli.io``, ``pbrcli.perception``,
``pbrcli.pipeline`` ...) and a thin command-line tool second (``pbrcli.cli``).
"""

__version__ = "0.1.0"

#: Version of the RUN folder layout. A RUN written by another layout version is
#: refused by the commands that read RUN folders.
RUN_FORMAT_VERSION = 1
