"""Long-horizon task definitions (format, schema check)."""
