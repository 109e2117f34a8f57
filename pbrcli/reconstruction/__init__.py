"""reconstruction layer of pbrmap (see docs/architecture.md and docs/reconstruction.md)."""

from pbrcli.errors import PbrmapError


class NotReconstructed(PbrmapError):
    """A target that cannot be reconstructed from this log; the message is the reason reported."""
