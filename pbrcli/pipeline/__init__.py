"""pipeline layer of pbrmap (see docs/architecture.md)."""
