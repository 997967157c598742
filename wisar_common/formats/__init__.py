"""One module per file format between stages: it owns the format's fields or columns, its version,
reading, writing and validation (docs/formats.md)."""
