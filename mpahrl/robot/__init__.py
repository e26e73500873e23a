"""The Fetch robot: joint spec (fetch_spec), Drake model (drake_fetch), SAPIEN reference (sapien_fetch)."""
