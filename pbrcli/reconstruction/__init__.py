"""reconstruction layer of pbrmap (see docs/architecture.md)."""
