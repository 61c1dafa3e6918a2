"""Shims for a checkout: `python -m services.<name>` runs `evplanner.services.<name>`, so compose
files that name `services.*` keep working there. This package is not installed (the wheel has
`evplanner.services` only, so no top-level `services` collides with another project's)."""
