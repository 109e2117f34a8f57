"""The planning layer's user error."""

from __future__ import annotations

from pbrcli.errors import PbrmapError


class PlanError(PbrmapError):
    """A plan that cannot be made from the input: a degenerate b-cylinder, a bad region, bad limits."""
