"""viz layer of pbrmap (see docs/architecture.md)."""
